# Table 1 no. 9: holding the phone near the ear (seed: not achieved with the xArm6).
name: phone
extends: default
description: The phone held at the user's right ear; the target follows the user's anthropometry.
adl: [9]
targets:
  - {name: phone_at_ear, landmark: ear_right, offset: [0.0, -0.20, 0.0], rpy: [-1.5707963267948966, 0, 0], adl: 9, paper_feasible: false,
     note: "seed: not achieved; the head margin applies"}
