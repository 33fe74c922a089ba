# Table 1 no. 6: opening/closing a drawer/oven (and the refrigerator; seed: X 45.75, Y 36.39, Z 87.63 cm).
name: kitchen
extends: default
description: Oven (door hinged at its bottom edge) and drawer cabinet ahead, refrigerator (door hinged vertically) to the right.
adl: [6]
bodies:
  - {name: floor, shape: box, size: [4.0, 4.0, 0.10], pose: {position: [0.0, 0.0, -0.05], rpy: [0, 0, 0]}, margin_m: 0.005}
  # oven: cabinet ahead of the chair, front face at x = 0.78
  - {name: oven_body, shape: box, size: [0.60, 0.60, 0.90], pose: {position: [1.10, -0.35, 0.45], rpy: [0, 0, 0]}, margin_m: 0.015}
  - name: oven_door
    shape: box
    size: [0.04, 0.56, 0.55]
    pose: {position: [0.78, -0.35, 0.475], rpy: [0, 0, 0]}
    margin_m: 0.01
    articulation: {type: revolute, axis: [0.0, 1.0, 0.0], point: [0.78, -0.35, 0.20], range: [0.0, 1.5707963267948966]}
  - {name: oven_handle, shape: cylinder, size: [0.012, 0.40], pose: {position: [0.74, -0.35, 0.70], rpy: [1.5707963267948966, 0, 0]}, margin_m: 0.0}
  # drawer cabinet next to the oven
  - {name: drawer_cabinet, shape: box, size: [0.60, 0.40, 0.90], pose: {position: [1.10, -0.90, 0.45], rpy: [0, 0, 0]}, margin_m: 0.015}
  - name: drawer_front
    shape: box
    size: [0.03, 0.38, 0.16]
    pose: {position: [0.785, -0.90, 0.80], rpy: [0, 0, 0]}
    margin_m: 0.01
    articulation: {type: prismatic, axis: [-1.0, 0.0, 0.0], point: [0.785, -0.90, 0.80], range: [0.0, 0.35]}
  - {name: drawer_handle, shape: cylinder, size: [0.010, 0.20], pose: {position: [0.75, -0.90, 0.80], rpy: [1.5707963267948966, 0, 0]}, margin_m: 0.0}
  # refrigerator to the right, front face at y = -0.78, door hinged on its rear vertical edge
  - {name: fridge_body, shape: box, size: [0.60, 0.60, 1.70], pose: {position: [-0.15, -1.10, 0.85], rpy: [0, 0, 0]}, margin_m: 0.015}
  - name: fridge_door
    shape: box
    size: [0.60, 0.04, 1.60]
    pose: {position: [-0.15, -0.78, 0.85], rpy: [0, 0, 0]}
    margin_m: 0.01
    articulation: {type: revolute, axis: [0.0, 0.0, 1.0], point: [-0.45, -0.78, 0.85], range: [0.0, 1.5707963267948966]}
  - {name: fridge_handle, shape: cylinder, size: [0.012, 0.30], pose: {position: [0.10, -0.74, 1.05], rpy: [0, 0, 0]}, margin_m: 0.0}
targets:
  # handles grasped from the wheelchair side
  - {name: oven_handle, position: [0.73, -0.42, 0.70], rpy: [0, 1.5707963267948966, 0], adl: 6, allowed_bodies: [oven_handle, oven_door]}
  - {name: drawer_handle, position: [0.74, -0.85, 0.80], rpy: [0, 1.5707963267948966, 0], adl: 6, allowed_bodies: [drawer_handle, drawer_front]}
  - {name: fridge_handle, position: [0.10, -0.73, 1.05], rpy: [1.5707963267948966, 0, 0], adl: 6, allowed_bodies: [fridge_handle, fridge_door]}
