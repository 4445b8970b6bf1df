"""Checking a grapple RgbdFrame and building the GrappleState answer (pure functions)."""
from __future__ import annotations

import numpy as np

from schemas import codec


def frame_arrays(frame, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(rgb HxWx3 uint8, depth HxW float32) of a loader_msgs/RgbdFrame; ValueError says what is wrong."""
    if frame.rgb.encoding != "rgb8":
        raise ValueError(f"rgb encoding must be rgb8, got {frame.rgb.encoding!r}")
    if frame.depth.encoding != "32FC1":
        raise ValueError(f"depth encoding must be 32FC1, got {frame.depth.encoding!r}")
    for name, image in (("rgb", frame.rgb), ("depth", frame.depth)):
        if (image.width, image.height) != (width, height):
            raise ValueError(f"{name} is {image.width}x{image.height}, the networks take {width}x{height}")
    try:
        rgb = codec.array_from_image(frame.rgb)
        depth = codec.array_from_image(frame.depth)
    except codec.DecodeError as exc:
        raise ValueError(str(exc)) from None
    if not np.isfinite(depth).any():
        raise ValueError("depth has no finite pixel (all NaN/inf)")
    return rgb, depth


def grapple_state(estimate, header):
    """loader_msgs/GrappleState from a models.counting.pipeline.Estimate, stamped like the frame."""
    return codec.msgtype("loader_msgs/msg/GrappleState")(
        header=header, opening_cm=float(estimate.opening_cm),
        opening_confidence=float(estimate.opening_confidence), log_count=int(estimate.log_count),
        count_confidence=float(estimate.count_confidence),
        count_probabilities=np.asarray(estimate.count_probabilities, dtype=np.float64),
    )
