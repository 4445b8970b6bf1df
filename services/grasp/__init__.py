"""Grasp inference service: virtual depth -> network -> best grasp in the base frame (thesis 3.4)."""
