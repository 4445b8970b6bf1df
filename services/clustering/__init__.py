"""Pile clustering service (thesis 3.2)."""
