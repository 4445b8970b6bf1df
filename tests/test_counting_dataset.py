"""The plant-driven grapple dataset generator: labels agree with the plant's truth."""
import numpy as np
import pytest

from crane import description as desc
from sim.grapple_dataset import MAX_HELD, bundle, generate


def test_bundle_packs_logs_in_the_bowl():
    rng = np.random.default_rng(0)
    for n in range(MAX_HELD + 1):
        logs = bundle(n, rng)
        assert len(logs) == n
        for across, depth, along, diameter in logs:
            assert 0.1 <= diameter <= (0.3 if n <= 3 else 0.2) and abs(across) < 0.3 and 0.2 < depth < 0.8
        # no two logs of the bundle overlap
        for i, a in enumerate(logs):
            for b in logs[:i]:
                assert np.hypot(a[0] - b[0], a[1] - b[1]) >= 0.5 * (a[3] + b[3]) - 1e-9


def test_loads_the_tongs_cannot_hold_are_refused_before_the_plant_starts(tmp_path):
    with pytest.raises(ValueError, match="loads of 0..4 logs only"):
        generate(4, 0, tmp_path / "x.npz", counts=(1, 1, 1, 1, 1, 1))
    with pytest.raises(ValueError, match="loads of 0..4 logs only"):
        generate(4, 0, tmp_path / "x.npz", balanced=True, loads=(5,))
    assert not (tmp_path / "x.npz").exists()


@pytest.mark.slow
def test_generated_samples_hold_what_they_say(tmp_path):
    out = tmp_path / "g.npz"
    data = generate(8, 11, out, size=64, balanced=True)
    assert out.exists()
    assert data["rgb"].shape == (8, 64, 64, 3) and data["depth"].dtype == np.float32
    assert list(data["count"]) == [0, 0, 0, 0, 1, 2, 3, 0]
    for labels, count, opening in zip(data["labels"], data["count"], data["opening_cm"]):
        assert set(np.unique(labels)) <= {0, 1, 2}
        assert (labels == 1).sum() > 20                      # the grapple is in view
        assert ((labels == 2).sum() > 0) == (count > 0)      # held logs labelled only when held
        assert desc.GRAPPLE.opening_min_cm - 1 <= opening <= desc.GRAPPLE.opening_max_cm + 1
    # Grapple pixels have depth (the renderer saw them), and empty openings spread over the range.
    assert all(np.isfinite(d[l == 1]).all() for d, l in zip(data["depth"], data["labels"]))
    assert np.ptp(data["opening_cm"][data["count"] == 0]) > 40


@pytest.mark.slow
def test_skewed_loads_are_held_as_staged_and_labelled_from_the_plant(tmp_path):
    data = generate(4, 11, tmp_path / "s.npz", size=64, counts=(0, 0, 1), skewed=1.0)
    assert list(data["count"]) == [2, 2, 2, 2]
    assert all((labels == 2).sum() > 0 for labels in data["labels"])
    # a skewed share of 0 draws no extra random numbers: the same frames as the default
    plain = generate(2, 11, tmp_path / "p.npz", size=64, balanced=True)
    again = generate(2, 11, tmp_path / "q.npz", size=64, balanced=True, skewed=0.0)
    assert np.array_equal(plain["depth"], again["depth"], equal_nan=True)


@pytest.mark.slow
def test_loads_grasped_from_piles_are_labelled_from_the_plant(tmp_path):
    from sim.pile_grasps import generate as generate_grasped
    out = tmp_path / "grasped.npz"
    data = generate_grasped(4, 1000, out, size=64, frames_per_load=2)
    n = len(data["count"])
    assert out.exists() and 4 <= n <= 8 and data["rgb"].shape[1:] == (64, 64, 3)
    assert set(data["count"].tolist()) <= {0, 1, 2, 3} and data["count"].max() > 0
    for labels, count in zip(data["labels"], data["count"]):
        assert (labels == 1).sum() > 20
        assert ((labels == 2).sum() > 0) == (count > 0)


def _ground_log(log_id, x, y, yaw):
    from sim.plant.plant import LogState
    c, s = np.cos(yaw), np.sin(yaw)
    return LogState(log_id, 2.6, 0.2, np.array([x, y, 0.1]), np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))


def test_a_grasp_aimed_at_a_pair_closes_between_two_parallel_neighbours_only():
    from sim.pile_grasps import grasp_aim
    rng = np.random.default_rng(0)
    pair = [_ground_log(1, 4.0, 0.0, 0.3), _ground_log(2, 4.0, 0.3, 0.35)]
    centre, yaw = grasp_aim(pair, rng, pair_fraction=1.0)
    assert centre[:2] == pytest.approx([4.0, 0.15]) and yaw in (pytest.approx(0.3), pytest.approx(0.35))
    crossed = [_ground_log(1, 4.0, 0.0, 0.3), _ground_log(2, 4.0, 0.3, 1.2)]   # 52 deg apart
    far = [_ground_log(1, 4.0, 0.0, 0.3), _ground_log(2, 4.0, 0.9, 0.3)]       # parallel, 0.9 m apart
    for logs in (crossed, far):
        centre, _ = grasp_aim(logs, rng, pair_fraction=1.0)
        assert any(centre[:2] == pytest.approx(log.position[:2]) for log in logs)
    centre, _ = grasp_aim(pair, rng, pair_fraction=0.0)
    assert any(centre[:2] == pytest.approx(log.position[:2]) for log in pair)


@pytest.mark.slow
def test_loads_grasped_from_piles_are_photographed_at_the_yards_verify_pose(tmp_path):
    from sim.pile_grasps import generate as generate_grasped
    data = generate_grasped(3, 1000, tmp_path / "verify.npz", size=64, frames_per_load=0, verify_frames=2)
    held = int((data["count"] > 0).sum())
    assert len(data["count"]) >= 3 and held % 2 == 0        # two frames of a held load, one of an empty grapple
    assert data["facing"].all()


def test_the_verify_pose_holds_the_load_where_the_trajectory_service_lifts_it():
    """The yard counts a load at the lift point; frames of it from lower down taught the counting
    branch a grapple 10 px lower in the image than the yard's (session 17)."""
    from services.trajectory.settings import Settings as TrajectorySettings
    from sim.pile_grasps import VERIFY_CENTRE_HEIGHT_M, PileLoader, photograph_verify
    from sim.plant.plant import Plant
    from sim.plant.settings import CameraSettings, PlantSettings
    low, high = VERIFY_CENTRE_HEIGHT_M
    assert low <= TrajectorySettings().lift_height_m <= high
    plant = Plant(PlantSettings(seed=3), CameraSettings(grapple_size=64, crane_rate_hz=0, grapple_rate_hz=0))
    try:
        loader = PileLoader(plant)
        loader.move((4.0, 0.0, 2.5), 0.0, 2.0, 0.5)
        frames = photograph_verify(plant, loader, np.random.default_rng(0), 1)
        centre = plant.kinematics.grapple_centre(plant.encoder_joints())
        assert len(frames) == 1 and low - 0.05 <= centre[2] <= high + 0.05
    finally:
        plant.close()


def test_pile_grasps_refuse_an_empty_request(tmp_path):
    from sim.pile_grasps import generate as generate_grasped
    with pytest.raises(ValueError, match="at least one load"):
        generate_grasped(0, 1000, tmp_path / "g.npz")
    with pytest.raises(ValueError, match="frame per load"):
        generate_grasped(2, 1000, tmp_path / "g.npz", frames_per_load=0, verify_frames=0)


def test_merged_datasets_keep_every_frame_and_refuse_other_sizes(tmp_path):
    from models.counting.dataset import FIELDS, load, merge

    def write(path, n, size):
        arrays = {"rgb": np.zeros((n, size, size, 3), np.uint8), "depth": np.ones((n, size, size), np.float32),
                  "labels": np.zeros((n, size, size), np.uint8), "opening_cm": np.arange(n, dtype=np.float32),
                  "count": np.full(n, n % 4, np.uint8), "facing": np.ones(n, bool), "swing_rad": np.zeros(n)}
        np.savez(path, **arrays)
        return path

    a, b = write(tmp_path / "a.npz", 3, 16), write(tmp_path / "b.npz", 2, 16)
    merged = merge([a, b], tmp_path / "ab.npz")
    assert set(FIELDS) <= set(load(tmp_path / "ab.npz")) and len(merged["count"]) == 5
    assert merged["opening_cm"].tolist() == [0, 1, 2, 0, 1] and merged["count"].tolist() == [3, 3, 3, 2, 2]
    with pytest.raises(ValueError, match="frame sizes differ"):
        merge([a, write(tmp_path / "c.npz", 2, 8)], tmp_path / "ac.npz")


def test_no_samples_is_refused_not_written(tmp_path):
    from sim.grapple_dataset import save_samples
    with pytest.raises(ValueError, match="no sample to write"):
        save_samples([], tmp_path / "empty.npz", "all rejected")
    assert not (tmp_path / "empty.npz").exists()


def test_the_counting_evaluation_refuses_a_negative_scene_seed(capsys):
    from sim.eval_counting import main
    with pytest.raises(SystemExit):
        main(["table52", "--first-seed", "-1"])
    assert "--first-seed must be >= 0" in capsys.readouterr().err


def test_counting_frames_needs_a_dataset_and_refuses_one_without_its_arrays(tmp_path):
    from sim.eval_counting import main
    with pytest.raises(SystemExit, match="--data needs at least one"):
        main(["frames", "--out", str(tmp_path)])
    np.savez(tmp_path / "bad.npz", rgb=np.zeros((1, 4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="missing arrays"):
        main(["frames", "--data", str(tmp_path / "bad.npz"), "--out", str(tmp_path)])


@pytest.mark.parametrize("module", ["sim.eval_counting", "sim.grapple_dataset"])
def test_a_negative_noise_scale_is_refused(module, capsys):
    import importlib
    main = importlib.import_module(module).main
    with pytest.raises(SystemExit):
        main((["table51"] if module == "sim.eval_counting" else []) + ["--preset", "zed2i", "--noise-scale", "-1"])
    assert "--noise-scale must be >= 0" in capsys.readouterr().err


def test_zed2i_grapple_frames_have_the_stereo_models_holes(tmp_path):
    """The counting data and evaluation under the stereo model draw their frames through it."""
    ideal = generate(2, 5, tmp_path / "ideal.npz", size=64, balanced=True)
    noisy = generate(2, 5, tmp_path / "zed.npz", size=64, balanced=True, preset="zed2i")
    assert np.isnan(noisy["depth"]).any() and not np.isnan(ideal["depth"]).any()


@pytest.mark.parametrize("module, argv, says", [
    ("sim.pile_grasps", ["--pairs", "1.5"], "--pairs in [0, 1]"),
    ("sim.pile_grasps", ["--verify-frames", "-1"], "--verify-frames must be >= 0"),
    ("sim.grapple_dataset", ["--skewed", "-0.1"], "--skewed must be in [0, 1]"),
    ("sim.eval_counting", ["verify", "--loads", "0"], "--loads must be >= 1"),
])
def test_the_new_dataset_and_evaluation_options_refuse_bad_values(module, argv, says, capsys, tmp_path):
    import importlib
    with pytest.raises(SystemExit):
        importlib.import_module(module).main([*argv, "--out", str(tmp_path / "x")])
    assert says in capsys.readouterr().err
