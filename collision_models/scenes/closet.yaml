# Table 1 no. 8: removing a hanger from the closet (seed: X 60.10, Y 43.97, Z 71.75 cm).
name: closet
extends: default
description: A closet to the right of the wheelchair; rail at 1.30 m along x with a hanger on it.
adl: [8]
bodies:
  - {name: floor, shape: box, size: [4.0, 4.0, 0.10], pose: {position: [0.0, 0.0, -0.05], rpy: [0, 0, 0]}, margin_m: 0.005}
  - {name: closet_back, shape: box, size: [1.20, 0.02, 2.00], pose: {position: [0.30, -1.12, 1.00], rpy: [0, 0, 0]}, margin_m: 0.015}
  - {name: closet_rail, shape: cylinder, size: [0.012, 1.10], pose: {position: [0.30, -0.82, 1.30], rpy: [0, 1.5707963267948966, 0]}, margin_m: 0.01}
  - {name: hanger_on_rail, shape: box, size: [0.012, 0.42, 0.20], pose: {position: [0.45, -0.82, 1.19], rpy: [0, 0, 0]}, margin_m: 0.005}
  - {name: hanger_hook, shape: capsule, size: [0.004, 0.05], pose: {position: [0.45, -0.82, 1.30], rpy: [0, 0, 0]}, margin_m: 0.0}
allowed_collisions:
  - [hanger, closet_rail]
  - [hanger_hook, closet_rail]
targets:
  # grasp of the hanger's neck below the hook, approaching from the wheelchair (-y)
  - {name: hanger_neck, position: [0.45, -0.66, 1.25], rpy: [1.5707963267948966, 0, 0], adl: 8, allowed_bodies: [hanger_on_rail, hanger_hook]}
