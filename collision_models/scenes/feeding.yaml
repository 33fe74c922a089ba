# Table 1 no. 7: taking food from a plate on a table to the mouth (seed: not achieved with the xArm6).
# The bite is presented, never delivered: the spoon tip stops at a stand-off in front of the lips
# and the user leans in (planner/adl_catalog.py bite_poses; docs/SAFETY.md, "Bite presentation").
name: feeding
extends: table
description: The table scene with a plate; the bite is presented in front of the user's mouth (anthropometry).
adl: [7]
remove: [cup_on_table]
bodies:
  - {name: plate, shape: cylinder, size: [0.12, 0.02], pose: {position: [0.78, -0.15, 0.75], rpy: [0, 0, 0]}, margin_m: 0.0}
allowed_collisions:
  - [spoon_bowl, plate]
  - [spoon_handle, plate]
targets:
  # the tool and the spoon pointing forward and 45 deg down, the spoon tip on the plate's centre
  - {name: plate_scoop, position: [0.67, -0.15, 0.87], rpy: [0, 2.356194490192345, 0], adl: 7, allowed_bodies: [plate], paper_feasible: false}
  # the lips (the user's mouth landmark): the bite is presented in front of them, the spoon pointing back at them
  - {name: mouth, landmark: mouth, rpy: [0, -1.5707963267948966, 0], adl: 7, paper_feasible: false,
     note: "the bite presentation's reference: the spoon tip stops at the stand-off from the face in front of it"}
