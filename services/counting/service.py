"""Counting service shell: "grapple_camera" -> the multi-branch network -> "grapple_state"."""
from __future__ import annotations

from pathlib import Path

import torch

from models.counting.inputs import FRAME_SIZE
from models.counting.pipeline import CountingPipeline
from runtime import MalformedMessage, Service

from .frames import frame_arrays, grapple_state
from .settings import Settings

ROOT = Path(__file__).resolve().parents[2]


def main(argv=None):
    svc = Service("counting", Settings, argv)
    s = svc.settings
    torch.set_num_threads(s.threads)
    weights = Path(s.weights_dir) if Path(s.weights_dir).is_absolute() else ROOT / s.weights_dir
    pipeline = CountingPipeline.load(weights, s.unet_file, threads=s.threads)
    out = svc.publisher("grapple_state")

    def on_frame(frame):
        try:
            rgb, depth = frame_arrays(frame, FRAME_SIZE, FRAME_SIZE)
        except ValueError as exc:
            raise MalformedMessage(str(exc)) from None
        out.put(grapple_state(pipeline.estimate(rgb, depth), frame.header))

    svc.subscribe("grapple_camera", on_frame, latest=True)
    svc.run()
