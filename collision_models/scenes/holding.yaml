# Table 1 no. 10: holding objects up to 10 lb (4.5 kg) (seed: not achieved; payload, not geometry).
name: holding
extends: table
description: The table scene with a 4 kg block.
adl: [10]
remove: [cup_on_table]
bodies:
  - {name: block_on_table, shape: box, size: [0.10, 0.10, 0.18], pose: {position: [0.76, -0.30, 0.83], rpy: [0, 0, 0]}, margin_m: 0.005}
targets:
  - {name: block_side, position: [0.76, -0.30, 0.86], rpy: [0, 1.5707963267948966, 0], adl: 10, allowed_bodies: [block_on_table], paper_feasible: false,
     note: "seed: not achieved (payload); geometry alone"}
