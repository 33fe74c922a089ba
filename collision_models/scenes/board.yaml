# Table 1 no. 5: holding a pen, drawing on a surface (seed: X 47.88, Y 28.21, Z 83.93 cm).
name: board
extends: default
description: A vertical drawing board in front-right of the wheelchair, facing it (-x), 0.80-1.30 m high.
adl: [5]
bodies:
  - {name: floor, shape: box, size: [4.0, 4.0, 0.10], pose: {position: [0.0, 0.0, -0.05], rpy: [0, 0, 0]}, margin_m: 0.005}
  - {name: board, shape: box, size: [0.02, 0.80, 0.60], pose: {position: [0.80, -0.30, 1.05], rpy: [0, 0, 0]}, margin_m: 0.0}
  - {name: board_stand, shape: box, size: [0.04, 0.04, 0.75], pose: {position: [0.82, -0.30, 0.375], rpy: [0, 0, 0]}, margin_m: 0.015}
allowed_collisions:
  - [pen, board]             # the pen tip touches the board while drawing
targets:
  # pen tip on the board (TCP pointing +x): two corners of the drawing area
  - {name: draw_low_right, position: [0.70, -0.45, 0.90], rpy: [0, 1.5707963267948966, 0], adl: 5}
  - {name: draw_high_left, position: [0.70, -0.20, 1.15], rpy: [0, 1.5707963267948966, 0], adl: 5}
