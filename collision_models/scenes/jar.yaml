# Table 1 no. 11: opening/closing the lid of a jar (seed: not achieved with the xArm6).
name: jar
extends: table
description: The table scene with a jar.
adl: [11]
remove: [cup_on_table]
bodies:
  - {name: jar_on_table, shape: cylinder, size: [0.045, 0.12], pose: {position: [0.74, -0.30, 0.80], rpy: [0, 0, 0]}, margin_m: 0.005}
targets:
  - {name: jar_lid, position: [0.74, -0.30, 0.90], rpy: [3.141592653589793, 0, 0], adl: 11, allowed_bodies: [jar_on_table], paper_feasible: false,
     note: "seed: not achieved (lid twisting needs a different gripper)"}
