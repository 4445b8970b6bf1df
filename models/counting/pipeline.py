"""The multi-branch network of Figure 5.2: RGB-D -> U-Net masks -> count and opening.

Used by the counting service and the evaluation, so both run exactly the same code. The branches
also see the mirrored frame (a grapple mirrored left-right has the same opening and count): the
two answers are averaged, and their disagreement is what the opening confidence reports.
Inference runs in onnxruntime (the torch networks exported in memory, once per input shape):
on this 2-core CPU it is 3-5x faster than eager torch for these small networks.
"""
from __future__ import annotations

import io
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .branch import Branch, counting_branch, opening_branch
from .inputs import branch_input, unet_input, unit_to_opening
from .unet import UNet

WEIGHTS_DIR = Path(__file__).parent / "weights"
BACKGROUND, GRAPPLE, LOGS = 0, 1, 2
# Opening confidence falls to 1/e when the frame and its mirror disagree by this much.
OPENING_SPREAD_CM = 10.0
# Fewer grapple pixels than this: the grapple is not in view, no opening can be read.
MIN_GRAPPLE_PIXELS = 30


@dataclass
class Estimate:
    opening_cm: float
    opening_confidence: float
    log_count: int
    count_confidence: float
    count_probabilities: np.ndarray   # (classes,): P(0), P(1), ... logs
    classes: np.ndarray               # (H, W) uint8 predicted class per pixel


def save_network(path: Path, net: torch.nn.Module, **meta) -> None:
    torch.save({"state_dict": net.state_dict(), "meta": meta}, path)


def load_network(path: Path) -> torch.nn.Module:
    blob = torch.load(path, map_location="cpu", weights_only=True)
    meta = blob["meta"]
    if meta["kind"] == "unet":
        net = UNet(in_channels=meta["in_channels"], widths=tuple(meta["widths"]))
    elif meta["kind"] == "counting":
        net = counting_branch(meta.get("classes", 4))   # weights before 0..4 counted 0..3
    elif meta["kind"] == "opening":
        net = opening_branch()
    else:
        raise ValueError(f"{path}: unknown network kind {meta['kind']!r}")
    net.load_state_dict(blob["state_dict"])
    return net.eval()


class Runner:
    """A torch network as a numpy function: onnxruntime (exported per input shape) or torch."""

    def __init__(self, net: torch.nn.Module, backend: str = "onnx", threads: int = 1):
        if backend not in ("onnx", "torch"):
            raise ValueError(f"backend must be 'onnx' or 'torch', got {backend!r}")
        self.net, self.backend, self.threads = net.eval(), backend, threads
        self.sessions: dict[tuple, object] = {}

    def _session(self, arrays):
        shapes = tuple(a.shape for a in arrays)
        if shapes not in self.sessions:
            import onnxruntime as ort
            names = [f"input{i}" for i in range(len(arrays))]
            buffer = io.BytesIO()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                torch.onnx.export(self.net, tuple(torch.from_numpy(a) for a in arrays), buffer,
                                  input_names=names, dynamo=False)
            options = ort.SessionOptions()
            options.intra_op_num_threads = self.threads
            options.inter_op_num_threads = 1
            self.sessions[shapes] = (names, ort.InferenceSession(
                buffer.getvalue(), options, providers=["CPUExecutionProvider"]))
        return self.sessions[shapes]

    def __call__(self, *arrays: np.ndarray) -> np.ndarray:
        arrays = [np.ascontiguousarray(a, dtype=np.float32) for a in arrays]
        if self.backend == "torch":
            with torch.inference_mode():
                return self.net(*(torch.from_numpy(a) for a in arrays)).numpy()
        names, session = self._session(arrays)
        return session.run(None, dict(zip(names, arrays)))[0]


def softmax(logits: np.ndarray, axis: int) -> np.ndarray:
    e = np.exp(logits - logits.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


class CountingPipeline:
    def __init__(self, unet: UNet, counting: Branch, opening: Branch, backend: str = "onnx",
                 threads: int = 1):
        self.unet, self.counting, self.opening = (Runner(n, backend, threads) for n in (unet, counting, opening))
        self.depth_only = unet.in_channels == 1
        self.count_classes = counting.outputs     # counts 0 .. count_classes - 1

    @classmethod
    def load(cls, weights_dir: Path = WEIGHTS_DIR, unet_file: str = "unet_rgbd.pt",
             backend: str = "onnx", threads: int = 1) -> "CountingPipeline":
        weights_dir = Path(weights_dir)
        return cls(load_network(weights_dir / unet_file), load_network(weights_dir / "counting.pt"),
                   load_network(weights_dir / "opening.pt"), backend, threads)

    def segment(self, rgb: np.ndarray | None, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Class map (H, W) uint8 and the per-pixel softmax (3, H, W)."""
        x = unet_input(None if self.depth_only else rgb, depth)
        probs = softmax(self.unet(x[None])[0], axis=0)
        return probs.argmax(0).astype(np.uint8), probs

    def branches(self, depth: np.ndarray, classes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Count probabilities (2, 4) and openings in cm (2,), for the frame and its mirror."""
        log_img, log_dist = branch_input(depth, classes == LOGS)
        all_img, all_dist = branch_input(depth, classes != BACKGROUND)
        logs = np.stack([log_img, log_img[:, :, ::-1]])
        grapple = np.stack([all_img, all_img[:, :, ::-1]])
        count_p = softmax(self.counting(logs, np.full(2, log_dist, np.float32)), axis=1)
        opening = self.opening(grapple, np.full(2, all_dist, np.float32))[:, 0]
        return count_p, unit_to_opening(opening)

    def estimate(self, rgb: np.ndarray | None, depth: np.ndarray) -> Estimate:
        classes, probs = self.segment(rgb, depth)
        count_p, openings = self.branches(depth, classes)
        p = count_p.mean(0)
        count = int(p.argmax())
        foreground = classes != BACKGROUND
        if (classes == GRAPPLE).sum() < MIN_GRAPPLE_PIXELS:
            opening_conf = 0.0
        else:
            seg_conf = float(probs.max(0)[foreground].mean())
            opening_conf = seg_conf * math.exp(-abs(float(openings[0] - openings[1])) / OPENING_SPREAD_CM)
        return Estimate(opening_cm=float(openings.mean()), opening_confidence=opening_conf,
                        log_count=count, count_confidence=float(p[count]),
                        count_probabilities=p.astype(np.float64), classes=classes)
