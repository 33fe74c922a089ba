# Table 1 no. 6, the drawer (catalog entry drawer_open): a drawer cabinet ahead and to the right.
# The chair is parked facing the cabinet, its footplate just short of it, the drawer ahead of the
# arm's mount: the drawer slides out along -x toward the chair, clear of the footplate.
name: drawer
extends: default
description: A drawer cabinet ahead of the chair, the drawer ahead of the arm's mount.
adl: [6]
bodies:
  - {name: floor, shape: box, size: [4.0, 4.0, 0.10], pose: {position: [0.0, 0.0, -0.05], rpy: [0, 0, 0]}, margin_m: 0.005}
  - {name: drawer_cabinet, shape: box, size: [0.60, 0.40, 0.90], pose: {position: [1.10, -0.90, 0.45], rpy: [0, 0, 0]}, margin_m: 0.015}
  - name: drawer_front
    shape: box
    size: [0.03, 0.38, 0.16]
    pose: {position: [0.785, -0.90, 0.80], rpy: [0, 0, 0]}
    margin_m: 0.01
    articulation: {type: prismatic, axis: [-1.0, 0.0, 0.0], point: [0.785, -0.90, 0.80], range: [0.0, 0.35]}
  - {name: drawer_handle, shape: cylinder, size: [0.010, 0.20], pose: {position: [0.75, -0.90, 0.80], rpy: [1.5707963267948966, 0, 0]}, margin_m: 0.0}
targets:
  - {name: drawer_handle, position: [0.74, -0.85, 0.80], rpy: [0, 1.5707963267948966, 0], adl: 6, allowed_bodies: [drawer_handle, drawer_front]}
