"""The Cornell grasping dataset reader on tiny files written in its own format."""
import math

import cv2
import numpy as np
import pytest

from models.grasp.metrics import angle_difference
from models.grasp.storage import load_cornell, read_cornell_depth, read_cornell_rectangles

PCD_HEADER = """# .PCD v.7 - Point Cloud Data file format
FIELDS x y z rgb index
SIZE 4 4 4 4 4
TYPE F F F F U
COUNT 1 1 1 1 1
WIDTH {n}
HEIGHT 1
VIEWPOINT 0 0 0 1 0 0 0
POINTS {n}
DATA ascii
"""


def write_rect(lines, corners):
    for x, y in corners:
        lines.append(f"{x:.3f} {y:.3f}")


def test_rectangles_convert_to_the_log_convention(tmp_path):
    # gripper opening (first edge) along image x, 40 px; jaws (second edge) along image y, 12 px
    lines = []
    write_rect(lines, [(300, 200), (340, 200), (340, 212), (300, 212)])
    write_rect(lines, [(100, 100), (float("nan"), 100), (1, 1), (2, 2)])     # NaN corners are skipped
    path = tmp_path / "pcd0100cpos.txt"
    path.write_text("\n".join(lines) + "\n")
    rects = read_cornell_rectangles(path)
    assert rects.shape == (1, 5)
    cx, cy, angle, length, width = rects[0]
    assert (cx, cy) == pytest.approx((320, 206))
    assert angle_difference(angle, math.pi / 2) < 1e-6     # the jaw line runs along image y
    assert (length, width) == pytest.approx((12, 40))


def test_depth_from_point_cloud_and_tiff_and_a_cropped_dataset(tmp_path):
    folder = tmp_path / "01"
    folder.mkdir()
    points = [(0.0, 0.0, 600.0, 0, 0), (30.0, 40.0, 1200.0, 0, 5 * 640 + 7), (0.0, 0.0, 700.0, 0, 479 * 640 + 639)]
    body = "\n".join(f"{x} {y} {z} {rgb} {i}" for x, y, z, rgb, i in points)
    (folder / "pcd0100.txt").write_text(PCD_HEADER.format(n=len(points)) + body + "\n")
    depth = read_cornell_depth(folder / "pcd0100")
    assert depth.shape == (480, 640)
    assert depth[0, 0] == pytest.approx(0.6)
    assert depth[5, 7] == pytest.approx(math.sqrt(30 ** 2 + 40 ** 2 + 1200 ** 2) / 1000)
    assert depth[479, 639] == pytest.approx(0.7)
    assert np.isnan(depth[100, 100])
    lines = []
    write_rect(lines, [(300, 200), (340, 200), (340, 212), (300, 212)])
    (folder / "pcd0100cpos.txt").write_text("\n".join(lines) + "\n")
    # a second image whose depth comes from the tiff GG-CNN's generate_cornell_depth writes
    tiff = np.full((480, 640), 0.8, np.float32)
    tiff[10, 600] = 0.0
    cv2.imwrite(str(folder / "pcd0101d.tiff"), tiff)
    lines = []
    write_rect(lines, [(600, 20), (600, 60), (612, 60), (612, 20)])
    (folder / "pcd0101cpos.txt").write_text("\n".join(lines) + "\n")
    data = load_cornell(tmp_path)
    assert data.depth.shape == (2, 300, 300) and data.rects.shape[0] == 2
    # image 0 is cropped around (320, 206): left 170, top 56
    assert data.rects[0, 0, :2] == pytest.approx((150, 150))
    # image 1 near the top-right corner: the crop is clamped to the image
    assert data.rects[1, 0, :2] == pytest.approx((606 - 340, 40))
    assert np.isnan(data.depth[1][10, 600 - 340]) and data.depth[1][0, 0] == pytest.approx(0.8)
    assert angle_difference(float(data.rects[1, 0, 2]), 0.0) < 1e-6
