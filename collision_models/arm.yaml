# Collision envelope of the xArm6 (base capsule ends at 0.13 m and link 1 reaches down to it, so the
# base and the upper arm are not in permanent contact at the shoulder): capsules (segment a -> b, radius) in each link's MDH frame, metres.
# The same shapes go into `adl-motion export-urdf` (as cylinder + two end spheres) and the FCL checker.
# Sizes envelope the vendor's link housings (xArm6 user manual drawings: ~ 120 mm housings at J1-J3,
# ~ 90 mm at J4-J6), rounded up; see docs/MODEL.md. The tubes between the joint housings are slimmer:
# the upper arm (link2, r 46 mm) and forearm (link4, r 40 mm) run side by side 93 mm apart at the
# vendor's zero pose, which the real arm reaches without contact (docs/SCENE.md).
links:
  link_base:
    - {radius: 0.065, a: [0.0, 0.0, 0.0], b: [0.0, 0.0, 0.13]}
  link1:
    - {radius: 0.062, a: [0.0, 0.0, -0.14], b: [0.0, 0.0, 0.0]}
  link2:
    - {radius: 0.046, a: [0.0, 0.0, 0.0], b: [0.2895, 0.0, 0.0]}
  link3:
    - {radius: 0.052, a: [0.0, 0.0, 0.0], b: [0.0775, 0.09, 0.0]}
  link4:
    - {radius: 0.040, a: [0.0, 0.0, -0.25], b: [0.0, 0.0, 0.0]}
  link5:
    - {radius: 0.045, a: [0.0, 0.0, 0.0], b: [0.076, 0.04, 0.0]}
  link6:
    - {radius: 0.040, a: [0.0, 0.0, -0.055], b: [0.0, 0.0, 0.0]}
  # The tool (default xArm Gripper) rides on link6: from the flange face to the fingertips.
  gripper:
    parent: link6
    shapes:
      - {radius: 0.045, a: [0.0, 0.0, 0.01], b: [0.0, 0.0, 0.14]}
# Allowed-collision matrix of the arm: pairs never checked. Adjacent links touch at their joints by
# construction; the gripper holds its grasped object ("attached" = any attached object); the base
# and link 1 sit on the wheelchair's mount. Scene files may add pairs (e.g. the grasped object and
# the table it stands on).
allowed_collisions:
  - [link_base, link1]
  - [link1, link2]
  - [link2, link3]
  - [link3, link4]
  - [link4, link5]
  - [link5, link6]
  - [link6, gripper]
  # joined through the wrist housing (link 5): always within the self margin, like adjacent links
  - [link5, gripper]
  - [link4, link6]
  - [gripper, attached]
  - [link6, attached]
  - [link_base, mount]
  - [link1, mount]
