"""The shipped log segmenter on held-out plant frames through the ZED 2i model at 640x360
(models/segmentation/samples.npz): a guard on the weights and the path through perception, with
tolerances at what they give today (sim/results/perception has the measured figures; the issue's
floors are not met yet)."""
from pathlib import Path

import numpy as np
import pytest

from cameras import PinholeCamera
from crane.kinematics import CraneModel
from services.perception.camera_pose import camera_pose
from services.perception.cloud import Frame
from services.perception.logs import detect_logs
from services.perception.pipeline import make_mask_source
from sim.eval_perception import perception_settings

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = np.load(ROOT / "models" / "segmentation" / "samples.npz")


def frames():
    width, height, fx, fy, cx, cy = SAMPLES["intrinsics"]
    camera = PinholeCamera(int(width), int(height), fx, fy, cx, cy)
    crane = CraneModel()
    for rgb, depth, slew, truth in zip(SAMPLES["rgb"], SAMPLES["depth"], SAMPLES["slew"], SAMPLES["truth"]):
        position, rotation = camera_pose(crane, float(slew))
        yield (Frame(rgb, depth.astype(np.float32), camera, position, rotation, 1),
               truth[np.isfinite(truth[:, 0])])


def found_right(estimates, truth, centroid_m=0.10, length_m=0.25, diameter_m=0.05) -> int:
    """True logs with an estimate this close (centroid, length, diameter) and within 5 deg of yaw."""
    right = 0
    for log in truth:
        centre, axis, length, diameter = log[:3], log[3:6], log[6], log[7]
        for e in estimates:
            yaw_gap = np.degrees(np.arccos(min(1.0, abs(float(e.fit.axis[:2] @ axis[:2]) /
                                                         (np.linalg.norm(e.fit.axis[:2]) * np.linalg.norm(axis[:2]))))))
            if (np.linalg.norm(e.centre - centre) < centroid_m and abs(e.length - length) < length_m
                    and abs(e.diameter - diameter) < diameter_m and yaw_gap < 5.0):
                right += 1
                break
    return right


def test_the_shipped_segmenter_finds_the_top_log_of_a_crossed_pair():
    frame, truth = list(frames())[0]
    learned = perception_settings("zed2i", "onnx")
    estimates = detect_logs(frame, make_mask_source(learned), learned)
    assert found_right(estimates, truth, centroid_m=0.10, length_m=0.15, diameter_m=0.08) >= 1
    assert len(estimates) <= len(truth)


def test_the_shipped_segmenter_reports_no_more_logs_than_a_pile_holds():
    frame, truth = list(frames())[1]
    learned = perception_settings("zed2i", "onnx")
    estimates = detect_logs(frame, make_mask_source(learned), learned)
    assert 1 <= len(estimates) <= len(truth)
    # the top log is among them: on its line within 0.15 m and 8 deg (at 640x360 the pile's lower
    # logs, 3-5 pixels wide, still come out as thick ones; see sim/results/perception/comparison.md)
    top = truth[np.argmax(truth[:, 2])]
    assert any(np.linalg.norm(np.cross(e.centre - top[:3], top[3:6])) < 0.15
               and abs(float(e.fit.axis @ top[3:6])) > np.cos(np.radians(8)) for e in estimates)
