"""The pluggable ONNX mask source, with a small instance-segmentation model built by the test.

The model (onnx.helper, opset 17) follows the contract of services/perception/README.md: it takes
image [1, 3, H, W] RGB 0..1 and returns masks [2, H, W] and scores [2]: instance 0 is whatever is
red, instance 1 whatever is blue. The test paints two touching logs red and blue, so the model's
masks, not depth geometry, must be what separates them.
"""
import math

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from services.perception.cloud import Frame
from services.perception.logs import detect_logs
from services.perception.pipeline import make_mask_source
from services.perception.segment_onnx import OnnxSegmenter
from services.perception.settings import Settings
from tests.test_perception_logs import CAMERA, assert_close, match, render_frame, truth_logs


def colour_instance_model(path):
    const = lambda name, values: helper.make_tensor(name, TensorProto.FLOAT, [len(values)], values)
    nodes = [
        helper.make_node("Split", ["image", "split"], ["r", "g", "b"], axis=1),
        helper.make_node("Sub", ["r", "g"], ["rg"]),
        helper.make_node("Sub", ["b", "g"], ["bg"]),
        helper.make_node("Concat", ["rg", "bg"], ["diff"], axis=0),          # [2, 1, H, W]
        helper.make_node("Sub", ["diff", "half"], ["centred"]),
        helper.make_node("Mul", ["centred", "gain"], ["logits"]),
        helper.make_node("Sigmoid", ["logits"], ["probs"]),
        helper.make_node("Squeeze", ["probs", "axis1"], ["masks"]),
        helper.make_node("Identity", ["score_values"], ["scores"]),
    ]
    inits = [
        helper.make_tensor("split", TensorProto.INT64, [3], [1, 1, 1]),
        const("half", [0.5]), const("gain", [20.0]), const("score_values", [0.9, 0.8]),
        helper.make_tensor("axis1", TensorProto.INT64, [1], [1]),
    ]
    graph = helper.make_graph(
        nodes, "colour_instances",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "H", "W"])],
        [helper.make_tensor_value_info("masks", TensorProto.FLOAT, [2, "H", "W"]),
         helper.make_tensor_value_info("scores", TensorProto.FLOAT, [2])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def test_onnx_masks_drive_the_log_fit(tmp_path):
    model = colour_instance_model(tmp_path / "colours.onnx")
    logs = truth_logs([(4.2, -0.5, 0.13, -0.3, 2.8, 0.26),
                       (4.2 + 0.25 * math.sin(0.3), -0.5 + 0.25 * math.cos(0.3), 0.12, -0.3, 2.4, 0.24)])
    depth, labels, position, rotation = render_frame(logs)
    rgb = np.full(depth.shape + (3,), 128, np.uint8)
    rgb[labels == 0] = (230, 20, 20)
    rgb[labels == 1] = (20, 20, 230)
    settings = Settings(mask_source="onnx", onnx_model=str(model))
    source = OnnxSegmenter(model, settings.onnx_score_threshold)   # the model's masks as they are
    frame = Frame(rgb, depth, CAMERA, position, rotation, settings.stride(CAMERA.width))
    found = detect_logs(frame, source, settings)
    assert len(found) == 2
    for i in range(2):
        assert_close(match(found, logs, i), logs, i)

    # both logs painted one colour: one model instance covers both; the geometric refinement
    # splits it along the fold between them, and without it the fit splits it (no single
    # cylinder fits two logs side by side)
    rgb[labels == 1] = (230, 20, 20)
    one_colour = Frame(rgb, depth, CAMERA, position, rotation, settings.stride(CAMERA.width))
    refined = detect_logs(one_colour, OnnxSegmenter(model, refine=make_mask_source(Settings())), settings)
    assert len(refined) == 2
    for i in range(2):
        assert_close(match(refined, logs, i), logs, i)
    unrefined = detect_logs(one_colour, source, settings)
    assert len(unrefined) == 2
    for i in range(2):
        assert_close(match(unrefined, logs, i), logs, i)


def test_onnx_contract_is_checked(tmp_path):
    with pytest.raises(FileNotFoundError):
        OnnxSegmenter(tmp_path / "missing.onnx")
    graph = helper.make_graph(
        [helper.make_node("Identity", ["image"], ["out"])], "wrong",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 1, 8, 8])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, [1, 1, 8, 8])])
    path = tmp_path / "wrong.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    with pytest.raises(ValueError, match="input 0 must be"):
        OnnxSegmenter(path)
    with pytest.raises(ValueError, match="needs onnx_model"):
        Settings(mask_source="onnx")
