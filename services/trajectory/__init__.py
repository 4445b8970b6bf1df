"""Trajectory service: IK, collision-free paths (OMPL), ruckig timing, setpoint streaming."""
