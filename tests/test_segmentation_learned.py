"""The learned log segmenter's parts: its targets, the instances made from its outputs, the ONNX
path in perception (with a hand-built semantic model), the training CLI's checks."""
import math

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from models.segmentation import train
from services.perception.cloud import Frame
from services.perception.logs import detect_logs
from models.segmentation.instances import NOT_LOG, UNASSIGNED_LOG, core_target, instances_from_outputs
from services.perception.segment_onnx import OnnxSegmenter
from services.perception.settings import Settings
from sim.segmentation_dataset import instances_of
from tests.test_perception_logs import CAMERA, assert_close, match, render_frame, truth_logs


def test_cores_of_touching_logs_do_not_touch():
    ids = np.full((20, 30), -1, np.int32)
    ids[5:15, 2:14] = 3       # two logs side by side
    ids[5:15, 14:26] = 7
    ids[0:3, 0:30] = 1000     # the crane
    instances = instances_of(ids)
    assert set(np.unique(instances)) == {0, 4, 8}
    core = core_target(instances)
    assert core[10, 8] == 1.0 and core[10, 20] == 1.0       # the middle of each log
    assert core[10, 13] < 0.5 and core[10, 14] < 0.5         # where they meet
    assert core[10, 2] < 0.5 and (core[instances == 0] == 0).all()
    labels = instances_from_outputs((instances > 0).astype(np.float32), core, np.ones(ids.shape, bool))
    assert len(np.unique(labels[labels >= 0])) == 2
    assert labels[10, 13] != labels[10, 14]                  # each border pixel to its own log
    assert (labels[instances == 0] == NOT_LOG).all()


def test_instances_leave_out_what_no_core_is_near():
    log = np.zeros((10, 40), np.float32)
    log[2:8, 1:39] = 1.0
    core = np.zeros_like(log)
    core[4:6, 2:8] = 1.0          # one core at the left end only
    candidate = np.ones(log.shape, bool)
    candidate[2, 1] = False       # no return there
    labels = instances_from_outputs(log, core, candidate)
    assert labels[5, 3] == 0 and labels[5, 12] == 0
    assert labels[5, 30] == UNASSIGNED_LOG                   # far from any core
    assert labels[2, 1] == NOT_LOG and labels[0, 0] == NOT_LOG


def semantic_colour_model(path):
    """log_core = sigmoid(gain * [r - g - 0.5, b - g - 0.5]): red pixels are log, blue ones core."""
    const = lambda name, values: helper.make_tensor(name, TensorProto.FLOAT, [len(values)], values)
    nodes = [
        helper.make_node("Split", ["image", "split"], ["r", "g", "b"], axis=1),
        helper.make_node("Sub", ["r", "g"], ["log"]),
        helper.make_node("Sub", ["b", "g"], ["core"]),
        helper.make_node("Concat", ["log", "core"], ["stack"], axis=1),
        helper.make_node("Sub", ["stack", "half"], ["centred"]),
        helper.make_node("Mul", ["centred", "gain"], ["logits"]),
        helper.make_node("Sigmoid", ["logits"], ["log_core"]),
    ]
    inits = [helper.make_tensor("split", TensorProto.INT64, [3], [1, 1, 1]),
             const("half", [0.5]), const("gain", [20.0])]
    graph = helper.make_graph(
        nodes, "semantic_colours",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "H", "W"]),
         helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, 1, "H", "W"])],
        [helper.make_tensor_value_info("log_core", TensorProto.FLOAT, [1, 2, "H", "W"])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def test_semantic_model_masks_drive_the_log_fit(tmp_path):
    """Two touching logs painted as one log region: the two cores the model marks in it are what
    make them two logs, and the fit uses only what the model calls log."""
    model = semantic_colour_model(tmp_path / "semantic.onnx")
    logs = truth_logs([(4.2, -0.5, 0.13, -0.3, 2.8, 0.26),
                       (4.2 + 0.25 * math.sin(0.3), -0.5 + 0.25 * math.cos(0.3), 0.12, -0.3, 2.4, 0.24)])
    depth, labels, position, rotation = render_frame(logs)
    rgb = np.full(depth.shape + (3,), 128, np.uint8)
    rgb[labels >= 0] = (230, 20, 20)
    rgb[core_target((labels + 1).astype(np.uint16)) > 0.6] = (230, 20, 230)
    settings = Settings(mask_source="onnx", onnx_model=str(model), onnx_refine_with_geometry=False)
    source = OnnxSegmenter(model)
    assert source.learned
    frame = Frame(rgb, depth, CAMERA, position, rotation, settings.stride(CAMERA.width))
    found = detect_logs(frame, source, settings)
    assert len(found) == 2
    for i in range(2):
        assert_close(match(found, logs, i), logs, i)


def test_training_refuses_a_dataset_whose_images_do_not_match(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, rgb=np.zeros((2, 16, 24, 3), np.uint8), depth=np.zeros((2, 16, 16), np.float16),
             instances=np.zeros((2, 16, 24), np.uint16))
    with pytest.raises(SystemExit, match="do not match"):
        train.load(path)
    np.savez(path, rgb=np.zeros((2, 12, 24, 3), np.uint8), depth=np.zeros((2, 12, 24), np.float16),
             instances=np.zeros((2, 12, 24), np.uint16))
    with pytest.raises(SystemExit, match="multiples of 8"):
        train.load(path)
    np.savez(path, rgb=np.zeros((2, 16, 24, 3), np.uint8), depth=np.zeros((2, 16, 24), np.float16))
    with pytest.raises(SystemExit, match="missing arrays"):
        train.load(path)
    with pytest.raises(SystemExit, match="no such dataset"):
        train.load(tmp_path / "missing.npz")


def test_noisy_depth_with_exact_masks_gives_logs_within_a_few_centimetres(tmp_path):
    """Under the ZED 2i model's depth noise (about 5 cm at 4-5 m), the rays of a log's mask give
    its radius, its place across the line of sight and its ends; the depths only its axis."""
    from cameras.stereo import StereoModel
    model = semantic_colour_model(tmp_path / "semantic.onnx")
    logs = truth_logs([(5.0, 0.8, 0.15, 0.9, 2.6, 0.3), (3.5, -1.5, 0.1, -1.2, 2.5, 0.2),
                       (4.2, -0.5, 0.13, -0.3, 2.8, 0.26)])
    depth, labels, position, rotation = render_frame(logs)
    rgb = np.full(depth.shape + (3,), 128, np.uint8)
    rgb[labels >= 0] = (230, 20, 20)
    rgb[core_target((labels + 1).astype(np.uint16)) > 0.6] = (230, 20, 230)
    texture = (np.random.default_rng(1).integers(60, 200, depth.shape + (1,)) * np.ones(3)).astype(np.uint8)
    settings = Settings(mask_source="onnx", onnx_model=str(model), disparity_sigma_px=StereoModel().disparity_sigma_px)
    errors = []
    for seed in range(3):
        noisy, _ = StereoModel.preset("zed2i").apply(depth, texture, CAMERA, np.random.default_rng(seed))
        frame = Frame(rgb, noisy, CAMERA, position, rotation, settings.stride(CAMERA.width))
        found = detect_logs(frame, OnnxSegmenter(model), settings)
        assert len(found) == 3
        for i in range(3):
            e = match(found, logs, i)
            errors.append((np.linalg.norm(e.centre - logs.centres[i]), abs(e.length - logs.lengths[i]),
                           abs(e.diameter - logs.diameters[i])))
    centroid, length, diameter = np.median(errors, axis=0)
    assert centroid < 0.08 and length < 0.12 and diameter < 0.025


def test_a_piece_of_crossed_logs_splits_into_its_lines():
    from services.perception.logs import split_by_lines
    width = 200
    canvas = np.zeros((120, width), np.uint8)
    cv2.line(canvas, (20, 20), (180, 100), 1, 7)      # one log, 7 px wide
    cv2.line(canvas, (30, 100), (170, 25), 2, 5)      # one across it
    idx = np.flatnonzero(canvas.ravel() > 0)
    lines = split_by_lines(idx, width)
    assert len(lines) == 2
    for line in lines:
        values = canvas.ravel()[line]
        assert np.mean(values == np.bincount(values).argmax()) > 0.85   # mostly one log's pixels


def test_training_refuses_missing_weights_and_a_crop_larger_than_the_frames(tmp_path):
    path = tmp_path / "small.npz"
    np.savez(path, rgb=np.zeros((2, 16, 24, 3), np.uint8), depth=np.zeros((2, 16, 24), np.float16),
             instances=np.zeros((2, 16, 24), np.uint16))
    with pytest.raises(SystemExit):
        train.main(["--data", str(path), "--init", str(tmp_path / "none.pt")])
    with pytest.raises(SystemExit):
        train.main(["--data", str(path), "--crop", "32", "--out", str(tmp_path)])


def test_the_dataset_generator_keeps_off_the_evaluation_seeds(capsys):
    from sim import segmentation_dataset
    with pytest.raises(SystemExit):
        segmentation_dataset.main(["--seed", "7", "--out", "/nonexistent/x.npz"])
    assert "evaluation scenes" in capsys.readouterr().err


def test_a_semantic_model_with_the_wrong_number_of_outputs_is_refused(tmp_path):
    """log_core must be [1, 2, H, W]: three channels get a message that says so."""
    nodes = [helper.make_node("Concat", ["image"], ["log_core"], axis=1)]
    graph = helper.make_graph(
        nodes, "three_channels",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "H", "W"])],
        [helper.make_tensor_value_info("log_core", TensorProto.FLOAT, [1, 3, "H", "W"])])
    path = tmp_path / "three.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    logs = truth_logs([(4.2, -0.5, 0.13, -0.3, 2.8, 0.26)])
    depth, labels, position, rotation = render_frame(logs)
    frame = Frame(np.zeros(depth.shape + (3,), np.uint8), depth, CAMERA, position, rotation, 2)
    with pytest.raises(ValueError, match=r"expected \[1, 2, H, W\]"):
        OnnxSegmenter(path).segment(frame, np.ones(frame.valid.shape, bool))
