"""Message-level perception: an RgbdFrame and the camera pose -> LogArray."""
from __future__ import annotations

import numpy as np

from cameras import PinholeCamera
from schemas import codec

from .cloud import Frame
from .logs import detect_logs, log_array_message
from .masks import MaskSource
from .segment_geometric import GeometricParams, GeometricSegmenter
from .settings import Settings


def make_mask_source(settings: Settings) -> MaskSource:
    geometric = GeometricSegmenter(GeometricParams(
        jump_factor=settings.jump_factor, jump_abs=settings.jump_abs,
        concave_threshold=settings.concave_threshold, min_pixels=settings.min_pixels))
    if settings.mask_source == "onnx":
        from .segment_onnx import OnnxSegmenter   # onnxruntime is only loaded when asked for
        return OnnxSegmenter(settings.onnx_model, settings.onnx_score_threshold, settings.onnx_threads,
                             refine=geometric if settings.onnx_refine_with_geometry else None)
    return geometric


def frame_from_message(rgbd, camera_position, camera_rotation, settings: Settings) -> Frame:
    """Decode an RgbdFrame; a frame whose images and CameraInfo disagree raises ValueError."""
    depth = codec.array_from_image(rgbd.depth)
    if rgbd.depth.encoding != "32FC1":
        raise ValueError(f"depth must be 32FC1 metres, got {rgbd.depth.encoding}")
    camera = PinholeCamera.from_camera_info(rgbd.info)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth {depth.shape[1]}x{depth.shape[0]} does not match CameraInfo "
                         f"{camera.width}x{camera.height}")
    if not (camera.fx > 0 and camera.fy > 0):
        raise ValueError(f"CameraInfo has no focal length (k = {list(rgbd.info.k)})")
    if not np.isfinite(depth).any():
        raise ValueError(f"depth has no valid pixel ({camera.width}x{camera.height}, all NaN): the stereo "
                         f"matcher found nothing (lens covered, too dark, or nothing within range)")
    rgb = None
    if rgbd.rgb.width and rgbd.rgb.height:
        if rgbd.rgb.encoding != "rgb8":
            raise ValueError(f"rgb must be rgb8, got {rgbd.rgb.encoding}")
        rgb = codec.array_from_image(rgbd.rgb)
        if rgb.shape[:2] != depth.shape:
            raise ValueError("rgb and depth sizes differ")
    return Frame(rgb, depth, camera, np.asarray(camera_position, float),
                 np.asarray(camera_rotation, float), settings.stride(camera.width))


def perceive(rgbd, camera_position, camera_rotation, source: MaskSource, settings: Settings,
             not_logs=None):
    """RgbdFrame + optical-frame pose in the base frame -> LogArray (stamped like the frame).

    not_logs: optional test of base-frame points that are known not to be logs (the crane body).
    """
    frame = frame_from_message(rgbd, camera_position, camera_rotation, settings)
    estimates = [e for e in detect_logs(frame, source, settings, not_logs)
                 if e.confidence >= settings.min_confidence]
    return log_array_message(estimates, rgbd.header)
