"""Pure functions of the counting pipeline: inputs, networks' shapes, frame checks, the answer."""
import numpy as np
import pytest
import torch

from models.counting.branch import COUNT_CLASSES, counting_branch, opening_branch
from models.counting.inputs import branch_input, opening_to_unit, unet_input, unit_to_opening
from models.counting.pipeline import WEIGHTS_DIR, CountingPipeline
from models.counting.unet import UNet
from schemas import codec
from services.counting.frames import frame_arrays, grapple_state

H = W = 128   # the branches' flattened 4x4 layout needs the trained size


def frame(rgb=None, depth=None, rgb_encoding="rgb8"):
    rgb = np.zeros((H, W, 3), np.uint8) if rgb is None else rgb
    depth = np.full((H, W), 5.0, np.float32) if depth is None else depth
    rgb_img = (codec.image_from_array(rgb, rgb_encoding) if rgb_encoding != "mono8"
               else codec.image_from_array(rgb[..., 0], "mono8"))
    return codec.msgtype("loader_msgs/msg/RgbdFrame")(
        header=codec.header(12.5, "camera_optical_frame"), rgb=rgb_img,
        depth=codec.image_from_array(depth, "32FC1"), info=codec.camera_info(W, H, 100, 100, (W - 1) / 2, (H - 1) / 2))


def test_opening_mapping_matches_thesis_range():
    assert opening_to_unit(-72.8) == pytest.approx(0.0)
    assert opening_to_unit(146.2) == pytest.approx(1.0)
    assert unit_to_opening(opening_to_unit(37.0)) == pytest.approx(37.0, abs=1e-4)
    assert unit_to_opening(1.7) == pytest.approx(146.2)   # clamped


def test_unet_input_channels_and_missing_depth():
    depth = np.full((H, W), 4.0, np.float32)
    depth[:10] = np.nan
    depth[20:30] = 6.0
    x = unet_input(np.full((H, W, 3), 255, np.uint8), depth)
    assert x.shape == (4, H, W) and x.dtype == np.float32
    assert np.allclose(x[:3], 1.0)
    assert np.all(x[3, :10] == 0) and np.allclose(x[3, 40:], 0.0) and np.allclose(x[3, 20:30], 2.0)
    assert unet_input(None, depth).shape == (1, H, W)


def test_branch_input_masks_depth_and_reports_distance():
    depth = np.full((H, W), 5.0, np.float32)
    depth[:, 32:] = 5.4
    mask = np.zeros((H, W), bool)
    mask[10:20, 20:40] = True
    image, distance = branch_input(depth, mask)
    assert image.shape == (3, H, W)
    assert np.array_equal(image[0] > 0, mask)
    assert np.all(image[1][~mask] == 0)
    assert image[1][mask].max() - image[1][mask].min() == pytest.approx(0.4 / 0.5)
    # The depth step inside the mask is an edge; flat parts and the outside are not.
    assert image[2][15, 31] == pytest.approx(3.0) and image[2][15, 25] == 0.0
    assert np.all(image[2][~mask] == 0)
    assert distance == pytest.approx(0.54, abs=0.05)
    empty, d0 = branch_input(depth, np.zeros((H, W), bool))
    assert not empty.any() and d0 == 0.0


def test_networks_keep_size_and_output_shapes():
    torch.manual_seed(0)
    unet = UNet().eval()
    with torch.inference_mode():
        assert unet(torch.zeros(2, 4, H, W)).shape == (2, 3, H, W)
        assert UNet(in_channels=1).eval()(torch.zeros(1, 1, H, W)).shape == (1, 3, H, W)
        assert counting_branch().eval()(torch.zeros(3, 3, H, W), torch.zeros(3)).shape == (3, COUNT_CLASSES)
        assert opening_branch().eval()(torch.zeros(3, 3, H, W), torch.zeros(3)).shape == (3, 1)
    bn_after_conv = [m for m in unet.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    convs = [m for m in unet.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d))]
    assert len(bn_after_conv) == len(convs) - 1    # every convolution but the 1x1 head


def test_pipeline_estimate_is_consistent():
    torch.manual_seed(0)
    pipe = CountingPipeline(UNet(), counting_branch(), opening_branch())
    rng = np.random.default_rng(0)
    est = pipe.estimate(rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
                        rng.uniform(3, 6, (H, W)).astype(np.float32))
    assert est.classes.shape == (H, W)
    assert est.count_probabilities.shape == (COUNT_CLASSES,) and est.count_probabilities.sum() == pytest.approx(1.0)
    assert pipe.count_classes == COUNT_CLASSES
    assert est.log_count == int(np.argmax(est.count_probabilities))
    assert est.count_confidence == pytest.approx(est.count_probabilities.max())
    assert -72.8 <= est.opening_cm <= 146.2 and 0.0 <= est.opening_confidence <= 1.0


def test_onnx_runtime_gives_the_torch_answers():
    torch.manual_seed(1)
    nets = (UNet().eval(), counting_branch().eval(), opening_branch().eval())
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = rng.uniform(3, 6, (H, W)).astype(np.float32)
    fast, slow = CountingPipeline(*nets, backend="onnx"), CountingPipeline(*nets, backend="torch")
    classes_fast, probs_fast = fast.segment(rgb, depth)
    classes_slow, probs_slow = slow.segment(rgb, depth)
    assert np.allclose(probs_fast, probs_slow, atol=1e-4)
    for a, b in zip(fast.branches(depth, classes_slow), slow.branches(depth, classes_slow)):
        assert np.allclose(a, b, atol=1e-3)


def test_frame_arrays_accepts_a_good_frame():
    depth = np.full((H, W), 5.0, np.float32)
    depth[0, 0] = np.nan
    rgb, d = frame_arrays(frame(depth=depth), W, H)
    assert rgb.shape == (H, W, 3) and d.shape == (H, W) and np.isnan(d[0, 0])


@pytest.mark.parametrize("bad, message", [
    (dict(rgb_encoding="bgr8"), "rgb encoding"),
    (dict(rgb_encoding="mono8"), "rgb encoding"),
    (dict(depth=np.full((H, W), np.nan, np.float32)), "no finite"),
    (dict(depth=np.full((H, 32), 5.0, np.float32)), "depth is 32x128"),
])
def test_frame_arrays_refuses_malformed_frames(bad, message):
    with pytest.raises(ValueError, match=message):
        frame_arrays(frame(**bad), W, H)


def test_frame_arrays_refuses_wrong_size_and_truncated_data():
    with pytest.raises(ValueError, match="the networks take 64x64"):
        frame_arrays(frame(), 64, 64)
    f = frame()
    f.depth.data = f.depth.data[:-4]
    with pytest.raises(ValueError, match="do not match"):
        frame_arrays(f, W, H)
    f = frame()
    f.depth.encoding = "16UC1"
    with pytest.raises(ValueError, match="depth encoding"):
        frame_arrays(f, W, H)


def test_grapple_state_round_trips_through_cdr():
    torch.manual_seed(0)
    est = CountingPipeline(UNet(), counting_branch(), opening_branch()).estimate(
        np.zeros((H, W, 3), np.uint8), np.full((H, W), 5.0, np.float32))
    header = codec.header(12.5, "camera_optical_frame")
    msg = codec.decode(codec.encode(grapple_state(est, header)), "loader_msgs/msg/GrappleState")
    assert msg.log_count == est.log_count and msg.opening_cm == pytest.approx(est.opening_cm)
    assert codec.seconds(msg.header.stamp) == pytest.approx(12.5)
    assert np.allclose(msg.count_probabilities, est.count_probabilities)


def test_shipped_weights_on_held_out_plant_frames():
    """The trained weights, not random ones: the held-out frames are segmented, counted and their
    opening read to the README's figures (Table 5.1: opening RMSE 3.5 cm empty .. 8.2 cm with 3)."""
    samples = np.load(WEIGHTS_DIR.parent / "samples.npz")
    pipe = CountingPipeline.load()
    right, errors = 0, []
    for rgb, depth, labels, count, opening in zip(samples["rgb"], samples["depth"], samples["labels"],
                                                  samples["count"], samples["opening_cm"]):
        est = pipe.estimate(rgb, depth)
        assert (est.classes == labels).mean() > 0.85
        right += est.log_count == count
        errors.append(est.opening_cm - opening)
    assert right >= len(errors) - 1
    assert np.sqrt(np.mean(np.square(errors))) < 8.2, errors
