"""Perception service: logs from the crane camera (thesis 3.1)."""
