"""The rectangle metric of the thesis (2.2.3): IoU > 25 % and angle difference <= 30 degrees.

A rectangle is (centre x, centre y, angle, length, width) in pixels and radians. `angle` is the
direction of the `length` side, measured counter-clockwise from the image +x (right) axis with
image y pointing up, i.e. angle = atan2(-dv, du). For log grasps the length side runs along the
log axis (the direction the grapple tongs close across) and the width side across the log(s);
angles are compared modulo pi (a grasp and its half-turn are the same grasp).
"""
from __future__ import annotations

import math
from typing import Iterable, Sequence

import cv2
import numpy as np

Rectangle = Sequence[float]   # (cx, cy, angle, length, width)


def angle_difference(a: float, b: float) -> float:
    """|a - b| modulo pi, in [0, pi/2]."""
    return abs((a - b + math.pi / 2) % math.pi - math.pi / 2)


def rectangle_corners(rect: Rectangle) -> np.ndarray:
    """(4, 2) corners in pixel coordinates (u right, v down)."""
    cx, cy, angle, length, width = (float(v) for v in rect[:5])
    along = np.array([math.cos(angle), -math.sin(angle)]) * length / 2
    across = np.array([math.sin(angle), math.cos(angle)]) * width / 2
    c = np.array([cx, cy])
    return np.array([c + along + across, c - along + across, c - along - across, c + along - across])


def rectangle_iou(a: Rectangle, b: Rectangle) -> float:
    """Intersection over union of two rotated rectangles (eq. 2.8)."""
    area_a, area_b = float(a[3]) * float(a[4]), float(b[3]) * float(b[4])
    if area_a <= 0 or area_b <= 0:
        return 0.0

    def as_cv(r):  # cv2 measures its angle clockwise in degrees on the y-down image
        return (float(r[0]), float(r[1])), (float(r[3]), float(r[4])), -math.degrees(float(r[2]))

    kind, points = cv2.rotatedRectangleIntersection(as_cv(a), as_cv(b))
    if kind == cv2.INTERSECT_NONE or points is None or len(points) < 3:
        return 0.0
    inter = float(cv2.contourArea(cv2.convexHull(points.astype(np.float32))))
    return inter / (area_a + area_b - inter)


def grasp_success(predicted: Rectangle, truths: Iterable[Rectangle], iou_threshold: float = 0.25,
                  angle_threshold: float = math.radians(30.0)) -> bool:
    """True when the prediction matches any ground-truth rectangle (IoU > 25 %, angle <= 30 deg).

    A prediction whose length or width is None or NaN (a network without a width head, as the
    log network of chapter 3.4) takes the size of each truth it is compared with, so only its
    centre and angle are judged.
    """
    cx, cy, angle = (float(v) for v in predicted[:3])
    length = predicted[3] if len(predicted) > 3 else None
    width = predicted[4] if len(predicted) > 4 else None
    for truth in truths:
        truth = [float(v) for v in truth[:5]]
        if any(math.isnan(v) for v in truth):
            continue
        if angle_difference(angle, truth[2]) > angle_threshold:
            continue
        pl = truth[3] if length is None or math.isnan(length) else float(length)
        pw = truth[4] if width is None or math.isnan(width) else float(width)
        if rectangle_iou((cx, cy, angle, pl, pw), truth) > iou_threshold:
            return True
    return False
