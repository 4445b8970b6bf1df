import math

import numpy as np
import pytest
import torch

from cameras import d435_depth, look_down_pose, render_depth
from models import grasp_success, rectangle_iou
from models.grasp.dataset import (JAW_SPAN_M, Scene, augment, draw_maps, graspable_groups, image_rectangles,
                                  make_sample, normalise_depth, sample_scene, world_grasps)
from models.grasp.inference import NETWORKS, build_network, post_process
from models.grasp.metrics import angle_difference
from models.grasp.summary import count_macs, parameter_count


# --- networks -------------------------------------------------------------------------------------

def test_table_2_1_parameter_count():
    assert parameter_count(build_network("ours", with_width=True)) == 78_820
    assert parameter_count(build_network("ours")) == 78_820 - 17   # log version: no width head


# ours by hand: 100^2*16*121 + 100^2*16*16*49 + 2*50^2*16*16*25 + 50^2*32*16*25 + 50^2*32*32*25
#   + 100^2*16*32*25 + 4 heads * 300^2*16, plus one per batch-norm element = 406.84 M
OURS_MACS = (100**2 * 16 * 121 + 100**2 * 256 * 49 + 2 * 50**2 * 256 * 25 + 50**2 * 512 * 25
             + 50**2 * 1024 * 25 + 100**2 * 512 * 25 + 4 * 300**2 * 16 + 100**2 * 16 + 50**2 * 48)


@pytest.mark.parametrize("name,params,gmacs", [("ours", 78_820, OURS_MACS / 1e9), ("ggcnn", 62_420, 0.528),
                                               ("ggcnn2", 66_676, 1.571)])
def test_networks_shapes_parameters_and_multiply_adds(name, params, gmacs):
    model = build_network(name, with_width=True)
    out = model(torch.zeros(2, 1, 300, 300))
    assert len(out) == 4 and all(o.shape == (2, 1, 300, 300) for o in out)
    assert len(build_network(name)(torch.zeros(1, 1, 300, 300))) == 3
    macs = sum(count_macs(model).values())
    print(f"{name}: {parameter_count(model):,} parameters, {macs / 1e9:.3f} G multiply-adds, "
          f"{2 * macs / 1e9:.3f} GFLOPs")
    assert parameter_count(model) == params
    assert macs / 1e9 == pytest.approx(gmacs, abs=0.001)


# --- metric -----------------------------------------------------------------------------------------

def test_rectangle_iou_known_overlaps():
    a = (50, 50, 0.3, 40, 10)
    assert rectangle_iou(a, a) == pytest.approx(1.0)
    assert rectangle_iou((10, 10, 0, 10, 4), (15, 10, 0, 10, 4)) == pytest.approx(1 / 3)
    assert rectangle_iou((10, 10, 0, 10, 4), (10, 10, math.pi / 2, 10, 4)) == pytest.approx(16 / 64)
    assert rectangle_iou((10, 10, 0, 10, 4), (40, 10, 0, 10, 4)) == 0.0
    assert rectangle_iou(a, (50, 50, 0.3 + math.pi, 40, 10)) == pytest.approx(1.0)


def test_grasp_success_thresholds():
    truth = (100, 100, 0.2, 60, 20)
    assert grasp_success((100, 100, 0.2 + math.pi, 60, 20), [truth])          # modulo pi
    assert grasp_success((100, 100, 0.2 + math.radians(29), None, None), [truth])
    assert not grasp_success((100, 100, 0.2 + math.radians(31), None, None), [truth])
    # 60 x 20 shifted 45 px along: overlap 15/60 -> IoU 15/105 < 25 %
    dx, dy = 45 * math.cos(0.2), -45 * math.sin(0.2)
    assert not grasp_success((100 + dx, 100 + dy, 0.2, None, None), [truth])
    assert grasp_success((100 + dx, 100 + dy, 0.2, None, None), [truth, (145, 90, 0.25, 60, 20)])
    assert not grasp_success((100, 100, 0.2, None, None), [[np.nan] * 5])
    assert angle_difference(math.radians(89), math.radians(-89)) == pytest.approx(math.radians(2))


# --- post-processing ----------------------------------------------------------------------------------

def test_post_process_finds_the_peak_and_its_angle():
    q = np.zeros((300, 300), np.float32)
    q[180:190, 60:70] = 1.0
    q[20, 20] = 3.0                         # a single-pixel spike is smoothed away
    angle = 1.3                             # beyond pi/4 so cos 2θ is negative
    cos2 = np.full_like(q, math.cos(2 * angle))
    sin2 = np.full_like(q, math.sin(2 * angle))
    g = post_process(q, cos2, sin2)
    assert (g.x, g.y) == pytest.approx((64.5, 184.5), abs=1.0)
    assert angle_difference(g.angle, angle) < 1e-5
    assert -math.pi / 2 <= g.angle < math.pi / 2
    with pytest.raises(ValueError):
        post_process(q, cos2[:10], sin2)


# --- dataset ------------------------------------------------------------------------------------------

def test_crossed_log_rests_on_the_lower_one():
    scene = Scene()
    scene.drop(0.0, 0.0, 0.0, 3.0, 0.4)
    scene.drop(0.0, 0.0, math.pi / 2, 3.0, 0.2)        # centred across: balanced on top
    assert scene.centres[0][2] == pytest.approx(0.2)
    assert scene.centres[1][2] == pytest.approx(0.4 + 0.1, abs=1e-6)
    assert scene.pitches[1] == pytest.approx(0.0)
    assert scene.supports[1] == {0}
    scene.drop(0.8, 1.0, math.pi / 2, 3.0, 0.2)        # off-centre: one end on the ground, tilted
    assert scene.supports[2] == {0}
    assert 0.05 < abs(scene.pitches[2]) < math.radians(30)
    assert 0.1 < scene.centres[2][2] < 0.5
    assert graspable_groups(scene) == [[1], [2]]        # the bottom log is not a top log


def test_parallel_touching_logs_make_one_grasp_and_stacked_top_logs_rest_in_grooves():
    scene = Scene()
    for y in (0.0, 0.3, 0.6):                           # touching, diameters 0.3
        scene.drop(0.0, y, 0.0, 3.0, 0.3)
    grasps = world_grasps(scene)
    assert len(grasps) == 1 and sorted(grasps[0].logs) == [0, 1, 2]
    assert grasps[0].width == pytest.approx(0.9) and grasps[0].centre[1] == pytest.approx(0.3)
    assert grasps[0].centre[2] == pytest.approx(0.3)
    scene.drop(0.0, 0.15, 0.0, 3.0, 0.3)               # into the groove between logs 0 and 1
    assert scene.centres[3][2] == pytest.approx(0.15 + math.sqrt(0.3 ** 2 - 0.15 ** 2), abs=1e-6)
    assert scene.supports[3] == {0, 1}
    assert sorted(sorted(g) for g in graspable_groups(scene)) == [[2], [3]]


def test_a_thin_log_leaning_on_a_thick_ones_flank_does_not_cover_it():
    scene = Scene()
    scene.drop(0.0, 0.0, 0.0, 3.5, 0.4)
    scene.drop(0.0, 0.29, 0.0, 3.5, 0.2)               # footprints overlap by 1 cm
    assert scene.centres[1][2] > 0.2                    # propped up on the flank...
    assert scene.supports[1] == set()                   # ...but beside it, not on it
    assert sorted(i for g in graspable_groups(scene) for i in g) == [0, 1]   # both top logs


def test_touching_logs_of_a_parallel_row_lie_side_by_side():
    for seed in range(20):
        scene = sample_scene(np.random.default_rng(seed), "parallel")
        assert all(not covered for covered in scene.supports)


def test_image_rectangle_angle_follows_log_yaw_minus_camera_yaw():
    cam = d435_depth(301, 301)
    scene = Scene()
    scene.drop(0.0, 0.0, 0.9, 3.0, 0.3)
    for cam_yaw in (0.0, 0.5, -2.0):
        pos, rot = look_down_pose([0, 0, 0], 4.0, cam_yaw)
        depth, labels = render_depth(cam, pos, rot, scene.cylinders(), return_labels=True)
        rects = image_rectangles(world_grasps(scene), cam, pos, rot, cam_yaw, labels)
        assert len(rects) == 1
        cx, cy, angle, length, width = rects[0]
        assert (cx, cy) == pytest.approx((150, 150), abs=0.01)
        assert angle_difference(angle, 0.9 - cam_yaw) < 1e-6
        # walking along the rectangle's angle stays on the log; across it falls off
        along = (cx + 40 * math.cos(angle), cy - 40 * math.sin(angle))
        across = (cx + 40 * math.sin(angle), cy + 40 * math.cos(angle))
        assert depth[int(round(along[1])), int(round(along[0]))] < 3.9
        assert depth[int(round(across[1])), int(round(across[0]))] == pytest.approx(4.0)
        assert width == pytest.approx(0.3 * cam.fx / (4.0 - 0.3), rel=1e-3)


def test_augment_moves_maps_and_rectangles_together():
    rng = np.random.default_rng(5)
    sample = make_sample(rng, kind="single", noise=False)
    x = normalise_depth(sample.depth)
    q0, _, _ = draw_maps(sample.rects, x.shape)
    checked = 0
    for seed in range(8):
        # the same warp applied to the quality map must land on the redrawn map
        xa, ra = augment(np.stack([x, q0], axis=-1), sample.rects, np.random.default_rng(seed))
        if not np.isfinite(ra[0, 0]):   # the rectangle was warped out of the image
            continue
        checked += 1
        warped_q = xa[..., 1] > 0.5
        qa, ca, sa = draw_maps(ra, x.shape)
        inter = (warped_q & (qa > 0)).sum()
        union = (warped_q | (qa > 0)).sum()
        assert inter / union > 0.7
        assert math.cos(2 * ra[0, 2]) == pytest.approx(float(ca[qa > 0][0]), abs=1e-6)
    assert checked >= 4, f"only {checked} of 8 warps kept the rectangle in the image"


def test_generated_samples_have_labels_noise_and_holes():
    rng = np.random.default_rng(11)
    for kind in ("single", "parallel", "crossed", "stacked", "pile"):
        s = make_sample(rng, kind=kind)
        assert s.depth.shape == (300, 300) and s.depth.dtype == np.float32
        assert len(s.rects) >= 1 and np.all(np.isfinite(s.rects))
        assert 3.0 <= s.camera_height <= 5.0
    with pytest.raises(ValueError):
        normalise_depth(np.full((300, 300), np.nan))


def test_a_few_training_steps_reduce_the_loss_on_a_batch():
    from models.grasp.storage import GraspData
    from models.grasp.dataset import pad_rects
    from models.grasp.train import make_batch, summed_mse
    rng = np.random.default_rng(2)
    samples = [make_sample(rng) for _ in range(4)]
    data = GraspData(np.stack([s.depth for s in samples]), np.stack([pad_rects(s.rects) for s in samples]))
    torch.manual_seed(0)
    model = build_network("ours")
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    x, targets = make_batch(data, range(4), None)
    losses = []
    for _ in range(8):
        loss = summed_mse(model(x), targets)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def test_all_networks_registered():
    assert set(NETWORKS) == {"ours", "ggcnn", "ggcnn2", "grconvnet"}


# GR-ConvNet at 300x300, by hand: conv1, conv2, conv3, 10 residual 3x3, three transposed (input
# pixels x in x out x k^2), four 2x2 heads, plus one per batch-norm element
GRCONVNET_MACS = (300**2 * 32 * 81 + 150**2 * 64 * 32 * 16 + 75**2 * 128 * 64 * 16 + 10 * 75**2 * 128 * 128 * 9
                  + 75**2 * 128 * 64 * 16 + 151**2 * 64 * 32 * 16 + 301**2 * 32 * 32 * 81 + 4 * 300**2 * 32 * 4
                  + 300**2 * 32 + 150**2 * 64 + 75**2 * 128 * 11 + 151**2 * 64 + 301**2 * 32)


def test_grconvnet_has_the_papers_parameter_count():
    from models.grasp.grconvnet import GRConvNet
    # Kumra et al. (arXiv 1909.04810): 1.9 M parameters for the RGB-D (4-channel) network
    assert parameter_count(GRConvNet(with_width=True, input_channels=4)) == 1_900_900
    assert round(parameter_count(GRConvNet(with_width=True, input_channels=4)) / 1e5) / 10 == 1.9
    model = build_network("grconvnet", with_width=True)          # ours: depth only
    assert parameter_count(model) == 1_900_900 - 3 * 32 * 81
    out = model(torch.zeros(1, 1, 300, 300))
    assert len(out) == 4 and all(o.shape == (1, 1, 300, 300) for o in out)
    assert sum(count_macs(model).values()) / 1e9 == pytest.approx(GRCONVNET_MACS / 1e9, abs=0.001)


@pytest.mark.parametrize("angle", [0.0, 0.6, -1.2])
def test_best_grasp_moves_to_the_middle_of_the_quality_ridge(angle):
    # a graspable stretch 120 px long along `angle`, its peak near one end (as the argmax falls
    # anywhere on a stretch the labels mark uniformly)
    q = np.zeros((300, 300), np.float32)
    centre, along = np.array([150.0, 140.0]), np.array([math.cos(angle), -math.sin(angle)])
    for t in np.arange(-60, 61, 0.5):
        u, v = np.round(centre + t * along).astype(int)
        q[v - 2:v + 3, u - 2:u + 3] = 0.8
    u, v = np.round(centre + 50 * along).astype(int)
    q[v, u] = 1.0
    zero = np.zeros_like(q)
    cos2, sin2 = zero + math.cos(2 * angle), zero + math.sin(2 * angle)
    moved = post_process(q, cos2, sin2, sigma=0.0)
    assert np.hypot(moved.x - centre[0], moved.y - centre[1]) < 3.0
    kept = post_process(q, cos2, sin2, sigma=0.0, ridge_fraction=0.0)
    assert np.hypot(kept.x - u, kept.y - v) < 1e-6


# --- the pile rules (issue 17): top-most logs, a jaw that fits between the neighbours, several
# parallel logs in one grasp

def test_pile_rule_only_the_top_most_logs_are_labelled():
    scene = Scene()
    scene.drop(0.0, -0.16, 0.0, 3.0, 0.3)
    scene.drop(0.0, 0.16, 0.0, 3.0, 0.3)
    scene.drop(0.0, 0.0, 0.0, 2.6, 0.25)                 # in the groove, on both
    (grasp,) = world_grasps(scene)
    assert grasp.logs == (2,)


def test_pile_rule_the_jaw_must_fit_between_the_neighbours():
    alone = Scene()
    alone.drop(0.0, 0.0, 0.0, 3.0, 0.15)
    (free,) = world_grasps(alone)
    beside = Scene()
    beside.drop(0.0, 0.0, 0.0, 3.0, 0.15)                 # a thin log ...
    beside.drop(0.8, 0.35, 0.0, 1.2, 0.4)                 # ... with a thick one beside its +x half
    grasp = next(g for g in world_grasps(beside) if g.logs == (0,))
    assert grasp.length < free.length - 0.5               # cut to where the tongs can come down
    along = grasp.centre[0]
    assert along < -0.2                                   # away from the thick log
    assert along + grasp.length / 2 <= 0.8 - 0.6 - JAW_SPAN_M / 2 + 0.05
    boxed = Scene()
    boxed.drop(0.0, 0.0, 0.0, 2.6, 0.15)
    boxed.drop(0.0, 0.35, 0.0, 3.0, 0.4)                  # thick logs on both sides, all along
    boxed.drop(0.0, -0.35, 0.0, 3.0, 0.4)
    assert [g.logs for g in world_grasps(boxed)] == [(1,), (2,)]   # the thin one between: no label


def test_pile_rule_parallel_logs_that_fit_in_the_jaw_are_one_grasp():
    scene = Scene()
    scene.drop(0.0, 0.0, 0.0, 3.0, 0.3)
    scene.drop(0.0, 0.45, 0.0, 3.0, 0.3)                  # 15 cm apart: not touching, 0.75 m across
    (grasp,) = world_grasps(scene)
    assert sorted(grasp.logs) == [0, 1] and grasp.width == pytest.approx(0.75, abs=0.01)
    wide = Scene()
    wide.drop(0.0, 0.0, 0.0, 3.0, 0.3)
    wide.drop(0.0, 0.7, 0.0, 3.0, 0.3)                    # 1.0 m across: more than the jaw takes
    assert sorted(g.logs for g in world_grasps(wide)) == [(0,), (1,)]


def test_the_training_cli_refuses_a_dataset_of_another_image_size(tmp_path, capsys):
    from models.grasp import train
    folder = tmp_path / "odd"
    folder.mkdir()
    np.save(folder / "depth.npy", np.zeros((4, 200, 300), np.float16))
    np.save(folder / "rects.npy", np.full((4, 16, 5), np.nan, np.float32))
    with pytest.raises(SystemExit, match=r"refusing .*odd: .*depth.npy: images of 200x300 pixels .* take 300x300"):
        train.main(["--data", str(folder), "--out", str(tmp_path / "run"), "--epochs", "1"])
    np.save(folder / "depth.npy", np.zeros((4, 300, 300), np.float16))
    np.save(folder / "rects.npy", np.full((3, 16, 5), np.nan, np.float32))
    with pytest.raises(SystemExit, match=r"rects.npy: shape \(3, 16, 5\) does not match 4 images"):
        train.main(["--data", str(folder), "--out", str(tmp_path / "run"), "--epochs", "1"])
    assert not (tmp_path / "run").exists()
