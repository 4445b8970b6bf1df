"""The learned log segmenter's parts: its labels, the instances made from its classes, the ONNX
path in perception (with a hand-built semantic model), the training CLI's checks."""
import math

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from models.segmentation import train
from services.perception.cloud import Frame
from services.perception.logs import detect_logs
from services.perception.masks import NOT_LOG, UNASSIGNED_LOG, instances_from_classes
from services.perception.segment_onnx import OnnxSegmenter
from services.perception.settings import Settings
from sim.segmentation_dataset import labels_of
from tests.test_perception_logs import CAMERA, assert_close, match, render_frame, truth_logs


def test_labels_mark_contact_only_where_logs_meet():
    ids = np.full((20, 30), -1, np.int32)
    ids[5:15, 2:14] = 3       # two logs side by side
    ids[5:15, 14:26] = 7
    ids[0:3, 0:30] = 1000     # the crane
    labels, instances = labels_of(ids)
    assert set(np.unique(instances)) == {0, 4, 8}
    contact = labels == 2
    assert contact[:, 12:16].any() and not contact[:, :12].any() and not contact[:, 17:].any()
    assert (labels[8:12, 3:10] == 1).all()          # inside a log, beside the ground: plain log
    assert (labels[ids < 0] == 0).all() and (labels[ids == 1000] == 0).all()


def test_instances_are_log_regions_cut_at_contacts():
    probs = np.zeros((3, 10, 12), np.float32)
    probs[0] = 1.0
    probs[:, 2:8, 1:11] = 0.0
    probs[1, 2:8, 1:11] = 1.0
    probs[1, 2:8, 6] = 0.0
    probs[2, 2:8, 6] = 1.0    # a contact line across the region
    candidate = np.ones((10, 12), bool)
    candidate[2, 1] = False   # no return there
    labels = instances_from_classes(probs, candidate)
    assert len(set(np.unique(labels[labels >= 0]))) == 2
    assert labels[3, 2] != labels[3, 9]
    assert (labels[2:8, 6] == UNASSIGNED_LOG).all()
    assert labels[2, 1] == NOT_LOG and labels[0, 0] == NOT_LOG


def semantic_colour_model(path):
    """classes = softmax(gain * [0.5, r - g, b - g]): red pixels are log, blue ones contact."""
    const = lambda name, values: helper.make_tensor(name, TensorProto.FLOAT, [len(values)], values)
    nodes = [
        helper.make_node("Split", ["image", "split"], ["r", "g", "b"], axis=1),
        helper.make_node("Sub", ["r", "g"], ["log"]),
        helper.make_node("Sub", ["b", "g"], ["contact"]),
        helper.make_node("Mul", ["r", "zero"], ["r0"]),
        helper.make_node("Add", ["r0", "half"], ["background"]),
        helper.make_node("Concat", ["background", "log", "contact"], ["stack"], axis=1),
        helper.make_node("Mul", ["stack", "gain"], ["logits"]),
        helper.make_node("Softmax", ["logits"], ["classes"], axis=1),
    ]
    inits = [helper.make_tensor("split", TensorProto.INT64, [3], [1, 1, 1]),
             const("zero", [0.0]), const("half", [0.5]), const("gain", [20.0])]
    graph = helper.make_graph(
        nodes, "semantic_colours",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "H", "W"]),
         helper.make_tensor_value_info("depth", TensorProto.FLOAT, [1, 1, "H", "W"])],
        [helper.make_tensor_value_info("classes", TensorProto.FLOAT, [1, 3, "H", "W"])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def test_semantic_model_masks_drive_the_log_fit(tmp_path):
    """Two touching logs painted as one region: the contact the model marks between them is what
    makes them two logs, and the fit uses only what the model calls log."""
    model = semantic_colour_model(tmp_path / "semantic.onnx")
    logs = truth_logs([(4.2, -0.5, 0.13, -0.3, 2.8, 0.26),
                       (4.2 + 0.25 * math.sin(0.3), -0.5 + 0.25 * math.cos(0.3), 0.12, -0.3, 2.4, 0.24)])
    depth, labels, position, rotation = render_frame(logs)
    rgb = np.full(depth.shape + (3,), 128, np.uint8)
    rgb[labels >= 0] = (230, 20, 20)
    own, other = labels == 0, labels == 1
    near_other = np.zeros_like(own)
    for dy, dx in ((0, 2), (0, -2), (2, 0), (-2, 0), (0, 1), (0, -1), (1, 0), (-1, 0)):
        near_other |= np.roll(other, (dy, dx), axis=(0, 1))
    rgb[own & near_other] = (20, 20, 230)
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
             labels=np.zeros((2, 16, 24), np.uint8))
    with pytest.raises(SystemExit, match="do not match"):
        train.load(path)
    np.savez(path, rgb=np.zeros((2, 12, 24, 3), np.uint8), depth=np.zeros((2, 12, 24), np.float16),
             labels=np.zeros((2, 12, 24), np.uint8))
    with pytest.raises(SystemExit, match="multiples of 8"):
        train.load(path)
    with pytest.raises(SystemExit, match="no such dataset"):
        train.load(tmp_path / "missing.npz")
