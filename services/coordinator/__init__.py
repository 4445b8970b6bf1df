"""Cycle coordinator: the loading cycle state machine (perceive ... tally), events, inventory."""
