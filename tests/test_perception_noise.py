"""Perception told the stereo camera's noise: the ground's noise is no log, the tolerance grows
with the square of range, an ideal camera changes nothing."""
import numpy as np
import pytest

from cameras.stereo import StereoModel
from services.perception.cloud import Frame
from services.perception.logs import candidate_pixels, depth_sigma, tolerance
from services.perception.settings import Settings
from tests.test_perception_logs import CAMERA, render_frame, truth_logs

LOGS = truth_logs([(4.5, -0.6, 0.15, 0.4, 2.7, 0.30)])


def noisy_frame(settings, seed=0):
    depth, labels, position, rotation = render_frame(LOGS)
    rgb = (np.random.default_rng(1).integers(60, 200, depth.shape + (1,)) * np.ones(3)).astype(np.uint8)
    noisy, _ = StereoModel.preset("zed2i").apply(depth, rgb, CAMERA, np.random.default_rng(seed))
    s = settings.stride(CAMERA.width)
    return Frame(None, noisy, CAMERA, position, rotation, s), labels[::s, ::s]


@pytest.mark.parametrize("seed", [0, 1])
def test_the_grounds_noise_is_not_taken_for_logs(seed):
    told = Settings(disparity_sigma_px=StereoModel().disparity_sigma_px)
    frame, labels = noisy_frame(told, seed)
    ground, log = labels < 0, labels >= 0
    naive = candidate_pixels(frame, Settings())
    aware = candidate_pixels(frame, told)
    assert (naive & ground).sum() > 0.1 * ground.sum()      # the 3 cm threshold sees ground noise
    assert (aware & ground).sum() < 0.02 * ground.sum()
    assert (aware & log).sum() > 0.75 * log.sum()            # and keeps the log


def test_the_tolerance_grows_with_the_square_of_depth():
    told = Settings(disparity_sigma_px=0.15)
    frame, _ = noisy_frame(told)
    camera = np.asarray(frame.camera_position)
    axis = np.asarray(frame.camera_rotation)[:, 2]
    near, far = camera + 4.0 * axis, camera + 8.0 * axis
    assert tolerance(frame, told, far[None]) == pytest.approx(4 * tolerance(frame, told, near[None]), rel=1e-3)
    assert float(depth_sigma(frame, told, 4.0)) == pytest.approx(16 * 0.15 / (CAMERA.fx * 0.12))
    # an ideal camera: the fixed tolerance
    assert tolerance(frame, Settings(), far[None]) == Settings().inlier_tolerance


@pytest.mark.parametrize("field, value, message", [
    ("disparity_sigma_px", -0.1, "disparity_sigma_px must not be negative"),
    ("stereo_baseline_m", 0.0, "stereo_baseline_m must be positive"),
    ("noise_k", 0.0, "noise_k must be positive"),
])
def test_a_bad_noise_setting_is_refused_by_name(field, value, message):
    with pytest.raises(ValueError, match=message):
        Settings(**{field: value})
