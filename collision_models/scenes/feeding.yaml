# Table 1 no. 7: taking food from a plate on a table to the mouth (seed: not achieved with the xArm6).
name: feeding
extends: table
description: The table scene with a plate; the mouth target follows the user's anthropometry.
adl: [7]
remove: [cup_on_table]
bodies:
  - {name: plate, shape: cylinder, size: [0.12, 0.02], pose: {position: [0.78, -0.15, 0.75], rpy: [0, 0, 0]}, margin_m: 0.0}
allowed_collisions:
  - [spoon, plate]
targets:
  - {name: plate_scoop, position: [0.78, -0.18, 0.82], rpy: [3.141592653589793, 0, 0], adl: 7, allowed_bodies: [plate], paper_feasible: false}
  # spoon held in front of the mouth, pointing back at it; no contact with the face is planned
  - {name: mouth, landmark: mouth, offset: [0.17, 0.0, 0.0], rpy: [0, -1.5707963267948966, 0], adl: 7, paper_feasible: false,
     note: "seed: not achieved; the face margin keeps the gripper 12 cm away"}
