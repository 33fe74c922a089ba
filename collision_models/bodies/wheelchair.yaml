# Powered wheelchair, Permobil M3 Corpus class (mid-wheel drive), as primitives. Metres.
# Frame `wheelchair`: origin on the floor below the middle of the drive-wheel axle, x forward,
# y to the user's left, z up. Every dimension here is a parameter: a scene may override any of
# them under `wheelchair:`. Overall envelope ~0.61 m wide, ~1.1 m long, seat top 0.50 m
# (Permobil M3 Corpus product data, rounded; see docs/SCENE.md).
model: permobil_m3_corpus
overall_width: 0.61
seat_height: 0.50          # floor to the top of the cushion
seat_width: 0.46
seat_depth: 0.48
seat_thickness: 0.10
seat_front_x: 0.24         # front edge of the cushion
backrest_height: 0.55      # above the seat
backrest_thickness: 0.08
headrest_width: 0.26
headrest_height: 0.16
headrest_thickness: 0.07
headrest_gap: 0.03         # behind the back of the user's head
armrest_height: 0.24       # above the seat: the elbow rests on it
armrest_length: 0.40
armrest_width: 0.07
armrest_thickness: 0.05
armrest_front_x: 0.22
chassis_length: 0.92
chassis_width: 0.52
chassis_rear_x: -0.47
chassis_bottom: 0.07
chassis_top: 0.38
drive_wheel_radius: 0.17
drive_wheel_width: 0.08
caster_radius: 0.08
caster_width: 0.05
caster_front_x: 0.36
caster_rear_x: -0.44
caster_track: 0.42         # lateral distance between the caster pairs
footplate_length: 0.20
footplate_width: 0.40
footplate_thickness: 0.03
footplate_front_x: 0.55
footplate_top: auto        # auto = fitted so the user's thighs rest level (seat height - popliteal height)
legrest_width: 0.08
joystick_side: left        # the arm is on the right; the user drives with the left hand
joystick_x: 0.24           # centre of the control panel (at the armrest front)
joystick_size: [0.12, 0.09, 0.11]
margins:
  wheelchair: 0.02         # furniture: the chair's own surfaces
  joystick: 0.08           # control panel: must never be touched
  mount: 0.01
# The arm's mount: right side, beside the front of the armrest. `base` is the wheelchair->base
# transform of the xArm6 base frame (configuration: docs/SCENE.md, "Frames and files"); the column carries it from the chassis.
mount_side: right
mount_base_position: [0.18, -0.41, 0.60]
mount_base_rpy: [0.0, 0.0, 0.0]
mount_column_size: [0.10, 0.10]
