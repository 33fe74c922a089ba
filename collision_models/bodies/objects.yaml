# Objects the gripper can carry (attached to the TCP). Pose = object frame in the TCP frame
# (TCP z = approach direction, between the fingertips). Metres.
objects:
  bottle:   {shape: cylinder, size: [0.035, 0.22], pose: {position: [0.0, 0.0, 0.03], rpy: [1.5707963267948966, 0.0, 0.0]}, margin_m: 0.01}
  cup:      {shape: cylinder, size: [0.045, 0.10], pose: {position: [0.0, 0.0, 0.035], rpy: [1.5707963267948966, 0.0, 0.0]}, margin_m: 0.01}
  hanger:   {shape: box, size: [0.42, 0.012, 0.20], pose: {position: [0.0, 0.0, 0.11], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.01}
  pen:      {shape: capsule, size: [0.006, 0.13], pose: {position: [0.0, 0.0, 0.03], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.0}
  phone:    {shape: box, size: [0.075, 0.010, 0.15], pose: {position: [0.0, 0.0, 0.04], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.01}
  spoon:    {shape: capsule, size: [0.012, 0.16], pose: {position: [0.0, 0.0, 0.06], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.0}
  # the feeding spoon in two parts (ADL feed), along the TCP z like `spoon`: the handle in the gripper,
  # and the front 0.11 m (the bowl and the spoon's neck, one capsule 32 mm across, a conservative
  # envelope) whose tip, the spoon tip, is 0.156 m out. Only the front may enter the face margin
  # in a bite presentation; the handle ends 0.105 m behind the tip, so at the 20 mm least stand-off
  # it is still 125 mm from the face, outside its 120 mm margin (docs/SAFETY.md)
  spoon_handle: {shape: capsule, size: [0.006, 0.05], pose: {position: [0.0, 0.0, 0.02], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.0}
  spoon_bowl: {shape: capsule, size: [0.016, 0.08], pose: {position: [0.0, 0.0, 0.10], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.0}
