"""Networks, datasets and training/evaluation tools (see models/grasp/README.md)."""
from .grasp.metrics import grasp_success, rectangle_iou

__all__ = ["rectangle_iou", "grasp_success"]
