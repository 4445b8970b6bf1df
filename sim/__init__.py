"""The simulated plant and everything that reads simulator truth (never imported by services)."""
