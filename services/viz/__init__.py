"""Viz service: what Foxglove's 3D panel shows, live and from a recording: the crane's link transforms
("tf", from encoder forward kinematics) and markers ("markers": the crane's and the bunk's boxes from
the URDF, the logs seen and mapped, the piles, the chosen grasp)."""
