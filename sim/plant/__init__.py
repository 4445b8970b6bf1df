"""The pybullet plant: `Plant` for in-process use, `python -m sim.plant` for the service."""
from .plant import (BACKGROUND_ID, BUNK_ID, CRANE_ID, GRAPPLE_CLASS, GRAPPLE_CLOSE, GRAPPLE_HOLD,
                    GRAPPLE_OPEN, HELD_LOG_CLASS, HOME, CameraFrame, GrappleTruth, LogState, Plant)
from .settings import CameraSettings, PlantSettings

__all__ = ["Plant", "PlantSettings", "CameraSettings", "CameraFrame", "GrappleTruth", "LogState",
           "GRAPPLE_OPEN", "GRAPPLE_CLOSE", "GRAPPLE_HOLD", "HOME", "CRANE_ID", "BUNK_ID",
           "BACKGROUND_ID", "GRAPPLE_CLASS", "HELD_LOG_CLASS"]
