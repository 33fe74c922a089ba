# Objects the gripper can carry (attached to the TCP). Pose = object frame in the TCP frame
# (TCP z = approach direction, between the fingertips). Metres.
objects:
  bottle:   {shape: cylinder, size: [0.035, 0.22], pose: {position: [0.0, 0.0, 0.03], rpy: [1.5707963267948966, 0.0, 0.0]}, margin_m: 0.01}
  cup:      {shape: cylinder, size: [0.045, 0.10], pose: {position: [0.0, 0.0, 0.035], rpy: [1.5707963267948966, 0.0, 0.0]}, margin_m: 0.01}
  hanger:   {shape: box, size: [0.42, 0.012, 0.20], pose: {position: [0.0, 0.0, 0.11], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.01}
  pen:      {shape: capsule, size: [0.006, 0.13], pose: {position: [0.0, 0.0, 0.03], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.0}
  phone:    {shape: box, size: [0.075, 0.010, 0.15], pose: {position: [0.0, 0.0, 0.04], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.01}
  spoon:    {shape: capsule, size: [0.012, 0.16], pose: {position: [0.0, 0.0, 0.06], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.0}
  pill_bottle: {shape: cylinder, size: [0.02, 0.07], pose: {position: [0.0, 0.0, 0.02], rpy: [1.5707963267948966, 0.0, 0.0]}, margin_m: 0.01}
  jar:      {shape: cylinder, size: [0.045, 0.12], pose: {position: [0.0, 0.0, 0.03], rpy: [1.5707963267948966, 0.0, 0.0]}, margin_m: 0.01}
  weight_4kg: {shape: box, size: [0.10, 0.10, 0.18], pose: {position: [0.0, 0.0, 0.05], rpy: [0.0, 0.0, 0.0]}, margin_m: 0.01}
