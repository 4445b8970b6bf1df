"""Counting service: crane-camera grapple frames -> grapple opening and held-log count (chapter 5)."""
