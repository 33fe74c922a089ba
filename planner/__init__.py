"""adl-motion planner: robot model, kinematics, IK, dynamics, collision, planning pipeline."""
