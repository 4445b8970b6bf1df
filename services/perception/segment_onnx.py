"""Instance masks from an ONNX instance-segmentation model run with onnxruntime.

The model contract (services/perception/README.md):
  input 0: "image" float32 [1, 3, H, W], RGB scaled to 0..1 (H, W fixed by the model, or dynamic:
           then the frame is fed at the processing grid's size);
  input 1 (optional): "depth" float32 [1, 1, H, W], metres, 0 where there is no return;
  outputs: "masks" float32 [N, H', W'] or [N, 1, H', W'], per-instance probabilities 0..1, and
           "scores" float32 [N], instance confidences 0..1 (looked up by name, else outputs 0, 1);
           or, from a semantic model (models/segmentation), "log_core" float32 [1, 2, H', W'],
           per pixel P(log) and a core score (how far inside its log), from which
           models.segmentation.instances makes the instances.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from models.segmentation.instances import NOT_LOG, instances_from_outputs

from .cloud import Frame
from .masks import label_image_from_masks


class OnnxSegmenter:
    name = "onnx"

    def __init__(self, model_path: str | Path, score_threshold: float = 0.5, threads: int = 1,
                 refine=None):
        """refine: a GeometricSegmenter whose surface pieces split each model instance, so one
        mask over two touching logs still gives two logs (None: the model's masks as they are)."""
        import onnxruntime as ort

        path = Path(model_path)
        if not path.is_file():
            raise FileNotFoundError(f"ONNX model {path} not found")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        self.score_threshold = score_threshold
        self.refine = refine
        inputs = self.session.get_inputs()
        if not 1 <= len(inputs) <= 2:
            raise ValueError(f"{path}: the model must take 1 or 2 inputs (image[, depth]), has {len(inputs)}")
        self.inputs = [i.name for i in inputs]
        shape = inputs[0].shape
        if len(shape) != 4 or shape[1] not in (3, "3"):
            raise ValueError(f"{path}: input 0 must be [1, 3, H, W], is {shape}")
        self.size = (shape[3], shape[2]) if all(isinstance(d, int) for d in shape[2:]) else None
        names = [o.name for o in self.session.get_outputs()]
        # a semantic model: per pixel P(log) and a core score; the instances are made here
        self.learned = "log_core" in names
        if self.learned:
            self.outputs = ["log_core"]
        elif len(names) < 2:
            raise ValueError(f"{path}: the model must output masks and scores, or log_core; has {names}")
        else:
            self.outputs = ["masks", "scores"] if {"masks", "scores"} <= set(names) else names[:2]

    def segment(self, frame: Frame, candidate: np.ndarray) -> np.ndarray:
        if frame.rgb is None:
            raise ValueError("the ONNX mask source needs the RGB image")
        h, w = candidate.shape
        if self.learned:
            return self._learned(frame, candidate)
        size = self.size or (w, h)
        feed = self._feed(frame, size)
        masks, scores = self.session.run(self.outputs, feed)
        masks = np.asarray(masks, dtype=np.float32)
        scores = np.asarray(scores, dtype=np.float32).reshape(-1)
        if masks.ndim == 4 and masks.shape[1] == 1:
            masks = masks[:, 0]
        if masks.ndim != 3 or len(masks) != len(scores):
            raise ValueError(f"model output masks {masks.shape} and scores {scores.shape} do not match")
        labels = label_image_from_masks(masks, scores, (h, w), self.score_threshold)
        labels[~candidate] = -1
        if self.refine is None:
            return labels
        pieces = self.refine.segment(frame, candidate)
        both = (labels >= 0) & (pieces >= 0)
        pair = np.where(both, labels.astype(np.int64) * (int(pieces.max()) + 1) + pieces, -1)
        _, refined = np.unique(pair, return_inverse=True)
        refined = refined.reshape(labels.shape).astype(np.int32) - (1 if (~both).any() else 0)
        return refined

    def _feed(self, frame: Frame, size: tuple[int, int]) -> dict:
        rgb = np.asarray(frame.rgb)
        if rgb.shape[1::-1] != size:
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        feed = {self.inputs[0]: (rgb.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]}
        if len(self.inputs) == 2:
            depth = np.nan_to_num(np.asarray(frame.depth, dtype=np.float32), nan=0.0)
            if depth.shape[::-1] != size:
                depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
            feed[self.inputs[1]] = depth[None, None]
        return feed

    def _learned(self, frame: Frame, candidate: np.ndarray) -> np.ndarray:
        """A semantic model runs on the whole frame, not the processing grid (a far log is a few
        pixels wide); its instances are made there and then taken at the grid's pixels."""
        height, width = np.asarray(frame.depth).shape
        size = self.size or (width, height)
        feed = self._feed(frame, size)
        # the network pools three times: pad the frame to multiples of 8, crop its answer
        pad = ((0, 0), (0, 0), (0, -size[1] % 8), (0, -size[0] % 8))
        feed = {name: np.pad(value, pad, mode="edge") for name, value in feed.items()}
        (out,) = self.session.run(self.outputs, feed)
        out = np.asarray(out, dtype=np.float32)[0, :, :size[1], :size[0]]
        if out.shape[0] != 2:
            raise ValueError(f"model output log_core {out.shape}: expected [1, 2, H, W]")
        if out.shape[1:] != (height, width):
            out = np.stack([cv2.resize(c, (width, height), interpolation=cv2.INTER_LINEAR) for c in out])
        labels = instances_from_outputs(out[0], out[1], np.ones((height, width), bool))
        s = frame.stride
        labels = labels[::s, ::s]
        labels[~candidate] = NOT_LOG
        return labels
