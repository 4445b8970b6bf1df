"""Grasp networks (Table 2.1 and the GG-CNN baselines), the log dataset, training and evaluation."""
from .metrics import angle_difference, grasp_success, rectangle_iou

__all__ = ["rectangle_iou", "grasp_success", "angle_difference"]
