# Table 1 no. 6: opening/closing an oven/refrigerator (seed: X 45.75, Y 36.39, Z 87.63 cm).
# Parking, as a wheelchair user parks at an oven with a drop-down door: parallel to the oven, beside
# the door, not facing it (facing it would put the footplate and knees where the door lands). The
# oven is a wall oven on the chair's right: its front at y = -1.02 m, 0.71 m from the chair's side
# (y = -0.305), its door hinged along its bottom edge at 0.58 m, the handle at 1.02 m. Dropped
# 70 deg the door's top edge comes to y = -0.56 m at 0.73 m high: beside the armrest, 25 cm clear
# of the chair and above the arm's mount (base at 0.60 m). The oven spans x 0.29-0.79 m, ahead of
# the mount column (x 0.13-0.23): the handle's arc stays in front of it. (A standard range oven,
# hinge at 0.20 m, drops the handle below the base, where the elbow folds onto the base and the
# wrist meets the user's right hand on every grasp turn; so does the wall oven 0.12 m nearer the chair.)
# The refrigerator (door_open's variant "fridge") stands ahead, front at x = 0.85 m, its door
# hinged on its right vertical edge, so the door swings open toward the chair's front-right.
name: kitchen
extends: default
description: Chair parked parallel to an oven on its right (door hinged at its bottom edge, drops toward the chair); a refrigerator ahead (door hinged on its right edge).
adl: [6]
bodies:
  - {name: floor, shape: box, size: [4.0, 4.0, 0.10], pose: {position: [0.0, 0.0, -0.05], rpy: [0, 0, 0]}, margin_m: 0.005}
  # wall oven: front face at y = -1.02 (facing +y, toward the chair), on a cabinet
  - {name: oven_body, shape: box, size: [0.50, 0.60, 1.13], pose: {position: [0.54, -1.32, 0.565], rpy: [0, 0, 0]}, margin_m: 0.015}
  - name: oven_door
    shape: box
    size: [0.50, 0.04, 0.50]
    pose: {position: [0.54, -1.00, 0.83], rpy: [0, 0, 0]}
    margin_m: 0.01
    # hinged along its bottom outer edge; opening turns it about -x (its top drops toward the chair)
    articulation: {type: revolute, axis: [-1.0, 0.0, 0.0], point: [0.54, -0.98, 0.58], range: [0.0, 1.5707963267948966]}
  - {name: oven_handle, shape: cylinder, size: [0.012, 0.36], pose: {position: [0.54, -0.94, 1.02], rpy: [0, 1.5707963267948966, 0]}, margin_m: 0.0}
  # refrigerator ahead: front face at x = 0.85 (facing -x), spanning y -0.32 .. -0.92
  - {name: fridge_body, shape: box, size: [0.60, 0.60, 1.70], pose: {position: [1.17, -0.62, 0.85], rpy: [0, 0, 0]}, margin_m: 0.015}
  - name: fridge_door
    shape: box
    size: [0.04, 0.60, 1.60]
    pose: {position: [0.85, -0.62, 0.85], rpy: [0, 0, 0]}
    margin_m: 0.01
    # hinged on its right vertical edge; opening turns it about +z (its free edge swings toward the chair's front-right)
    articulation: {type: revolute, axis: [0.0, 0.0, 1.0], point: [0.83, -0.92, 0.85], range: [0.0, 1.5707963267948966]}
  - {name: fridge_handle, shape: cylinder, size: [0.012, 0.30], pose: {position: [0.81, -0.40, 0.95], rpy: [0, 0, 0]}, margin_m: 0.0}
targets:
  # handles grasped from the chair's side, the handle along the TCP y axis (between the fingers)
  - {name: oven_handle, position: [0.54, -0.93, 1.02], rpy: [1.5707963267948966, 1.5707963267948966, 0], adl: 6, allowed_bodies: [oven_handle, oven_door]}
  - {name: fridge_handle, position: [0.80, -0.40, 0.95], rpy: [1.5707963267948966, 0, 1.5707963267948966], adl: 6, allowed_bodies: [fridge_handle, fridge_door]}
