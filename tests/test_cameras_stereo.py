"""The stereo camera model (cameras/stereo.py): its depth error against the stereo formula, where
its holes fall, that a seed gives one frame, and the plant's frames under it."""
from __future__ import annotations

import numpy as np
import pytest

from cameras.pinhole import PinholeCamera
from cameras.stereo import StereoModel, correlated_noise, occluded_in_right_view

CAMERA = PinholeCamera.from_fov(1280, 720, 110.0)   # the ZED 2i at HD720: fx = 448 px
TEXTURED = np.random.default_rng(5).integers(0, 255, (720, 1280, 3), dtype=np.uint8)
NOISE_ONLY = StereoModel(hole_fraction=0.0, occlusion_shadow=False, flying_pixels=False)


@pytest.mark.parametrize("z", [3.0, 5.0, 8.0])
def test_depth_error_on_a_flat_wall_follows_the_stereo_formula(z):
    wall = np.full((720, 1280), z, np.float32)
    errors = [NOISE_ONLY.apply(wall, TEXTURED, CAMERA, np.random.default_rng(seed))[0] - z for seed in range(4)]
    errors = np.stack(errors)
    sigma = z ** 2 * 0.15 / (CAMERA.fx * 0.12)        # sigma_z = z^2 sigma_d / (f B)
    assert NOISE_ONLY.depth_sigma(z, CAMERA.fx) == pytest.approx(sigma)
    assert np.isfinite(errors).all()
    assert np.std(errors) == pytest.approx(sigma, rel=0.1)
    assert abs(np.mean(errors)) < 0.2 * sigma
    # spatially correlated: neighbours' errors agree, pixels far apart do not
    e = errors[0]
    near = np.corrcoef(e[:, :-1].ravel(), e[:, 1:].ravel())[0, 1]
    far = np.corrcoef(e[:, :-40].ravel(), e[:, 40:].ravel())[0, 1]
    assert near > 0.9 and abs(far) < 0.1


def test_correlated_noise_has_unit_variance():
    values = np.stack([correlated_noise((360, 640), 4.0, np.random.default_rng(s)) for s in range(6)])
    assert values.std() == pytest.approx(1.0, rel=0.05)


def test_holes_fall_on_the_shadow_side_of_a_nearer_object():
    depth = np.full((720, 1280), 6.0, np.float32)
    depth[300:400, 600:700] = 3.0                     # a box in front of a wall
    model = StereoModel(hole_fraction=0.0, flying_pixels=False, disparity_sigma_px=0.0)
    out, _ = model.apply(depth, TEXTURED, CAMERA, np.random.default_rng(0))
    row = out[350]
    shadow = CAMERA.fx * 0.12 * (1 / 3.0 - 1 / 6.0)    # the disparity step: 9 px
    left = np.isnan(row[560:600])
    assert left[-int(shadow) + 1:].all() and not left[:-int(shadow) - 1].any()   # a band left of the box
    assert not np.isnan(row[600:760]).any()            # none on it or right of it
    # the same from the bare function
    disparity = CAMERA.fx * 0.12 / depth
    assert occluded_in_right_view(disparity, np.ones_like(depth, bool))[350, 600 - int(shadow):600].all()


def test_flying_pixels_lie_between_the_two_sides_of_an_edge():
    depth = np.full((200, 200), 6.0, np.float32)
    depth[:, 100:] = 3.0
    model = StereoModel(hole_fraction=0.0, occlusion_shadow=False, disparity_sigma_px=0.0)
    out, _ = model.apply(depth, TEXTURED[:200, :200], CAMERA, np.random.default_rng(1))
    edge = out[:, 99:101]
    assert ((edge > 3.0) & (edge < 6.0)).mean() > 0.9
    assert np.allclose(out[:, :98], 6.0) and np.allclose(out[:, 102:], 3.0)


def test_invalid_where_textureless_beyond_range_and_at_random():
    depth = np.full((720, 1280), 5.0, np.float32)
    depth[:, :100] = 25.0                              # beyond the ZED 2i's 20 m
    flat = TEXTURED.copy()
    flat[:, 1000:] = 128                               # a painted, textureless surface
    out, _ = StereoModel(flying_pixels=False).apply(depth, flat, CAMERA, np.random.default_rng(2))
    assert np.isnan(out[:, :95]).all() and np.isnan(out[:, 1010:]).all()
    holes = np.isnan(out[:, 200:900]).mean()
    assert 0.02 < holes < 0.04                         # hole_fraction 3 %


def test_the_same_seed_gives_the_same_frame_and_ideal_changes_nothing():
    depth = np.full((720, 1280), 5.0, np.float32)
    model = StereoModel.preset("zed2i")
    a = model.apply(depth, TEXTURED, CAMERA, np.random.default_rng(3))
    b = model.apply(depth, TEXTURED, CAMERA, np.random.default_rng(3))
    c = model.apply(depth, TEXTURED, CAMERA, np.random.default_rng(4))
    assert np.array_equal(a[0], b[0], equal_nan=True) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0], equal_nan=True)
    ideal = StereoModel.preset("ideal")
    assert ideal.apply(depth, TEXTURED, CAMERA, np.random.default_rng(3))[0] is depth
    assert np.allclose(ideal.extrinsic_error(np.random.default_rng(0)), np.eye(4))
    with pytest.raises(ValueError, match="preset must be one of"):
        StereoModel.preset("kinect")


def test_extrinsic_error_is_small_and_a_rigid_transform():
    errors = [StereoModel().extrinsic_error(np.random.default_rng(s)) for s in range(50)]
    angles = [np.degrees(np.arccos(np.clip((np.trace(e[:3, :3]) - 1) / 2, -1, 1))) for e in errors]
    shifts = [np.linalg.norm(e[:3, 3]) for e in errors]
    assert 0.1 < np.median(angles) < 1.0 and 0.005 < np.median(shifts) < 0.03
    for e in errors:
        assert np.allclose(e[:3, :3] @ e[:3, :3].T, np.eye(3), atol=1e-12)


def test_plant_frames_under_zed2i_are_noisy_textured_and_repeatable():
    from sim.plant.plant import Plant
    from sim.plant.settings import CameraSettings, PlantSettings
    from sim.scenes import random_yard
    scene = random_yard(201)
    frames = []
    for preset in ("ideal", "zed2i", "zed2i"):
        with Plant(PlantSettings(seed=4, settle_s=0.2), CameraSettings(preset=preset), scene) as plant:
            frames.append(plant.render_crane_camera())
            if preset == "zed2i":
                assert not np.allclose(plant.true_camera_pose(), plant.camera_pose())
    ideal, noisy, again = frames
    assert np.array_equal(noisy.depth, again.depth, equal_nan=True) and np.array_equal(noisy.rgb, again.rgb)
    assert np.allclose(noisy.pose, ideal.pose)          # the pose the pipeline is told
    both = np.isfinite(ideal.depth) & np.isfinite(noisy.depth)
    assert 0.03 < np.isnan(noisy.depth[np.isfinite(ideal.depth)]).mean() < 0.6
    assert 0.01 < np.median(np.abs(noisy.depth[both] - ideal.depth[both])) < 0.5


def test_bad_camera_model_settings_are_refused_by_name():
    from sim.plant.settings import CameraSettings
    with pytest.raises(ValueError, match="preset must be one of"):
        CameraSettings(preset="kinect")
    with pytest.raises(ValueError, match="noise_scale must not be negative"):
        CameraSettings(preset="zed2i", noise_scale=-1.0)
    with pytest.raises(ValueError, match="hole_fraction"):
        StereoModel(hole_fraction=1.0)
    with pytest.raises(ValueError, match="baseline_m must be positive"):
        StereoModel(baseline_m=0.0)
