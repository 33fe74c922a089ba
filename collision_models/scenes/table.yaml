# Table 1 no. 2: picking/placing objects from a table (seed: X 46.68, Y 40.92, Z 62.05 cm).
name: table
extends: default
description: A 0.74 m table in front of the wheelchair (front edge just beyond the footrest), a cup on it.
adl: [2]
bodies:
  - {name: floor, shape: box, size: [4.0, 4.0, 0.10], pose: {position: [0.0, 0.0, -0.05], rpy: [0, 0, 0]}, margin_m: 0.005}
  - {name: table_top, shape: box, size: [0.80, 1.20, 0.04], pose: {position: [1.00, -0.10, 0.72], rpy: [0, 0, 0]}, margin_m: 0.015}
  - {name: table_leg_fr, shape: box, size: [0.05, 0.05, 0.70], pose: {position: [0.65, -0.65, 0.35], rpy: [0, 0, 0]}, margin_m: 0.015}
  - {name: table_leg_fl, shape: box, size: [0.05, 0.05, 0.70], pose: {position: [0.65, 0.45, 0.35], rpy: [0, 0, 0]}, margin_m: 0.015}
  - {name: cup_on_table, shape: cylinder, size: [0.045, 0.10], pose: {position: [0.75, -0.35, 0.79], rpy: [0, 0, 0]}, margin_m: 0.005}
allowed_collisions:
  - [attached, table_top]    # a carried object may be set down on the table
targets:
  # side grasp of the cup: TCP horizontal, pointing forward (+x)
  - {name: cup_side, position: [0.75, -0.35, 0.82], rpy: [0, 1.5707963267948966, 0], adl: 2, allowed_bodies: [cup_on_table]}
  - {name: place_left, position: [0.72, -0.05, 0.82], rpy: [0, 1.5707963267948966, 0], adl: 2}
