"""Virtual rendering service: the target pile seen by a virtual depth camera (thesis 3.3, 4.5)."""
