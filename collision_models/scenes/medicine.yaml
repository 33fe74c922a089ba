# Table 1 no. 4: holding medicine (seed: not achieved with the xArm6 and its two-finger gripper).
name: medicine
extends: table
description: The table scene with a pill bottle instead of the cup.
adl: [4]
remove: [cup_on_table]
bodies:
  - {name: pill_bottle_on_table, shape: cylinder, size: [0.02, 0.07], pose: {position: [0.72, -0.30, 0.775], rpy: [0, 0, 0]}, margin_m: 0.005}
targets:
  - {name: pill_bottle_top, position: [0.72, -0.30, 0.84], rpy: [3.141592653589793, 0, 0], adl: 4, allowed_bodies: [pill_bottle_on_table], paper_feasible: false,
     note: "seed: not achieved (gripper), the pose itself may be reachable"}
