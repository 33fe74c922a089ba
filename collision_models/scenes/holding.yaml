# Table 1 no. 10: holding objects up to 10 lb (4.54 kg) (seed: not achieved; payload).
# The block stands where the table scene's cup stands (y = -0.35 m, 11 cm right of the user's right
# hand): at y = -0.30 m the pre-grasp pose put link5 over the hand on both IK branches (-55 mm
# clearance), which refused every load, the light ones too. What limits the task here is joint
# torque, then the rating: 2.5 kg plans, 2.9 kg does not; up to 4.18 kg the load fits the xArm6's
# 5 kg rating with the 0.82 kg gripper but needs more than the 95 % of joint3's 32 N m allowed on
# the way to the block and the hand-over (torque_limit; 4.17 kg already in the home pose); 10 lb
# with the gripper is over the rating (payload_limit).
name: holding
extends: table
description: The table scene with a block (up to 10 lb) where the cup stands.
adl: [10]
remove: [cup_on_table]
bodies:
  - {name: block_on_table, shape: box, size: [0.10, 0.10, 0.18], pose: {position: [0.76, -0.35, 0.83], rpy: [0, 0, 0]}, margin_m: 0.005}
targets:
  - {name: block_side, position: [0.76, -0.35, 0.86], rpy: [0, 1.5707963267948966, 0], adl: 10, allowed_bodies: [block_on_table], paper_feasible: false,
     note: "seed: not achieved (payload); here 2 kg plans, 2.9 to 4.18 kg exceeds joint3's torque, 10 lb with the gripper the rating"}
