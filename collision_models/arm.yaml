# Collision envelope of the xArm6: capsules (segment a -> b, radius) in each link's MDH frame, metres.
# The same shapes go into `adl-motion export-urdf` (as cylinder + two end spheres) and the FCL checker.
# Sizes envelope the vendor's link housings (xArm6 user manual drawings: ~ 120 mm housings at J1-J3,
# ~ 90 mm at J4-J6), rounded up; see docs/MODEL.md.
links:
  link_base:
    - {radius: 0.065, a: [0.0, 0.0, 0.0], b: [0.0, 0.0, 0.16]}
  link1:
    - {radius: 0.062, a: [0.0, 0.0, -0.11], b: [0.0, 0.0, 0.0]}
  link2:
    - {radius: 0.058, a: [0.0, 0.0, 0.0], b: [0.2895, 0.0, 0.0]}
  link3:
    - {radius: 0.052, a: [0.0, 0.0, 0.0], b: [0.0775, 0.09, 0.0]}
  link4:
    - {radius: 0.046, a: [0.0, 0.0, -0.25], b: [0.0, 0.0, 0.0]}
  link5:
    - {radius: 0.045, a: [0.0, 0.0, 0.0], b: [0.076, 0.04, 0.0]}
  link6:
    - {radius: 0.040, a: [0.0, 0.0, -0.055], b: [0.0, 0.0, 0.0]}
  # The tool (default xArm Gripper) rides on link6: from the flange face to the fingertips.
  gripper:
    parent: link6
    shapes:
      - {radius: 0.045, a: [0.0, 0.0, 0.01], b: [0.0, 0.0, 0.14]}
