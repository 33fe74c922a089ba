# Table 1 no. 3: picking/placing objects from an upper shelf (seed: X 39.72, Y 27.64, Z 70.25 cm).
name: shelf
extends: default
description: A wall shelf unit to the right of the wheelchair; upper shelf board at 1.20 m, a box on it.
adl: [3]
bodies:
  - {name: floor, shape: box, size: [4.0, 4.0, 0.10], pose: {position: [0.0, 0.0, -0.05], rpy: [0, 0, 0]}, margin_m: 0.005}
  - {name: shelf_wall, shape: box, size: [1.20, 0.02, 1.80], pose: {position: [0.30, -0.98, 0.90], rpy: [0, 0, 0]}, margin_m: 0.015}
  - {name: upper_shelf, shape: box, size: [1.20, 0.30, 0.02], pose: {position: [0.30, -0.82, 1.19], rpy: [0, 0, 0]}, margin_m: 0.015}
  - {name: lower_shelf, shape: box, size: [1.20, 0.30, 0.02], pose: {position: [0.30, -0.82, 0.40], rpy: [0, 0, 0]}, margin_m: 0.015}
  - {name: item_on_shelf, shape: box, size: [0.06, 0.06, 0.12], pose: {position: [0.40, -0.76, 1.26], rpy: [0, 0, 0]}, margin_m: 0.005}
allowed_collisions:
  - [attached, upper_shelf]
targets:
  # side grasp from the wheelchair side: TCP horizontal, pointing to the right (-y)
  - {name: item_side, position: [0.40, -0.74, 1.27], rpy: [1.5707963267948966, 0, 0], adl: 3, allowed_bodies: [item_on_shelf]}
