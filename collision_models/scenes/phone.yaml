# Table 1 no. 9: holding the phone near the ear or put in speaker mode (seed: not achieved with the xArm6).
name: phone
extends: default
description: The phone held at the user's right ear, or in front of the face in speaker mode; the targets follow the user's anthropometry.
adl: [9]
targets:
  - {name: phone_at_ear, landmark: ear_right, offset: [0.0, -0.20, 0.0], rpy: [-1.5707963267948966, 0, 0], adl: 9, paper_feasible: false,
     note: "seed: not achieved; the head margin applies (planned only when the user's margins allow it)"}
  # Speaker mode. The gripper holds the phone by its top end (phone centre 4 cm beyond the TCP along
  # the tool axis), so the tool axis runs from the top to the microphone end; the screen is the
  # phone's face toward the user (its TCP y axis). The phone's centre is 28 cm from the face surface
  # (the face sphere of the user model), 20 deg right of straight ahead at the face centre's height,
  # toward the arm's side: inside the 0.30 m zone where the head's 0.15 m/s limit applies. The tool
  # axis is 40 deg off the line to the mouth and the screen normal 45 deg off the line to the face
  # centre: a pose closer to both lines leaves the xArm6's reach from the right-front mount.
  - {name: phone_speaker, landmark: mouth, offset: [0.2777, -0.1487, 0.0348], rpy: [2.3605, 1.0212, -1.9199], adl: 9,
     paper_feasible: false, note: "speaker mode: phone 28 cm in front of the face, screen toward it, microphone toward the mouth"}
