# Table 1 no. 1: picking/placing objects from the ground (seed section 4: X 55.85, Y 0.04, Z 51.28 cm).
name: ground
extends: default
description: A bottle standing on the floor to the right front of the wheelchair, beside the arm's mount.
adl: [1]
bodies:
  - {name: floor, shape: box, size: [4.0, 4.0, 0.10], pose: {position: [0.0, 0.0, -0.05], rpy: [0, 0, 0]}, margin_m: 0.005}
  - {name: bottle_on_floor, shape: cylinder, size: [0.035, 0.22], pose: {position: [0.50, -0.46, 0.11], rpy: [0, 0, 0]}, margin_m: 0.005}
allowed_collisions:
  - [bottle, floor]          # a carried bottle may be set down on the floor
targets:
  # top grasp of the bottle's neck: TCP pointing down
  - {name: bottle_top, position: [0.50, -0.46, 0.20], rpy: [3.141592653589793, 0, 0], adl: 1, allowed_bodies: [bottle_on_floor]}
