"""Trajectory service (thesis 4.1.2: path planning and trajectory generation)."""
from .service import main

main()
