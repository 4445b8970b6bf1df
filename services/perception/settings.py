"""[perception] settings."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Settings:
    # Where instance masks come from: the training-free depth-geometric segmenter, or an ONNX
    # instance-segmentation model (contract in services/perception/README.md).
    mask_source: Literal["geometric", "onnx"] = "geometric"
    onnx_model: str = ""
    onnx_score_threshold: float = 0.5
    onnx_threads: int = 1
    # Split each model instance along the geometric segmenter's cuts (one mask over two touching
    # logs still gives two logs; the pieces of one log are joined again after the fit).
    onnx_refine_with_geometry: bool = True
    # Frames are processed on a grid about this wide: every stride-th pixel, stride =
    # round(width / grid_width), at least 1 (a 1280x720 frame becomes 640x360).
    grid_width: int = 640
    # Ground: the known plane z = 0 of the base frame, or a RANSAC plane fitted to each frame.
    ground: Literal["known", "ransac"] = "known"
    # Leave out the crane's own body and the bunk (URDF boxes placed by encoder FK).
    mask_crane_body: bool = True
    # The depth camera's noise: sigma_z = z^2 disparity_sigma_px / (fx baseline) (a stereo camera;
    # 0: exact depth). Thresholds grow with it: a candidate must stand noise_k sigma above the
    # ground, a surface point lies within noise_k sigma of its log.
    disparity_sigma_px: float = 0.0
    stereo_baseline_m: float = 0.12
    noise_k: float = 2.5
    # Log candidates: returns this far above the ground (m) ...
    min_height: float = 0.03
    # ... and below this (the boom and grapple are higher when the crane is parked).
    max_height: float = 3.0
    # Geometric segmenter: a depth jump of jump_factor pixel footprints + jump_abs cuts; so does a
    # concave fold whose normal change per metre exceeds concave_threshold.
    jump_factor: float = 4.0
    jump_abs: float = 0.02
    concave_threshold: float = 0.15
    # Pieces with fewer grid pixels are ignored (noise, a log seen through a gap).
    min_pixels: int = 30
    # Cylinder fit: a point within this distance (m) of the surface is on it.
    inlier_tolerance: float = 0.02
    # Points this far past a fitted end (m) are still collected for the final fit.
    end_margin: float = 0.15
    # Pieces of one log: axes within this angle, radii within this fraction, gap at most (m).
    merge_angle_deg: float = 8.0
    merge_radius_ratio: float = 0.35
    merge_max_gap: float = 1.2
    # Depth difference (m) that tells "something in front" / "seen past" from "the log itself".
    visibility_margin: float = 0.04
    # Plausible logs (anything else, e.g. a bunk stake, is not reported).
    min_diameter: float = 0.06
    max_diameter: float = 0.8
    # A piece fitting a thicker cylinder than this is tried as logs side by side first (m).
    max_log_diameter: float = 0.5
    min_length: float = 0.3
    # The shortest log of the yard's assortment, m (0: off; the thesis' logs are 2.5-2.8 m, 4.1.3).
    # A log seen shorter than this, with an end hidden (under another log, in a depth hole, at the
    # image border), is taken to go on past that end to this length. Grasped at the middle of its
    # visible part, a 2.6 m log half hidden in a heap was held 0.5 m off centre, hung 20-45 deg
    # tilted and fell off the bunk (yard seed 200).
    min_log_length: float = 0.0
    max_rms_fraction: float = 0.25
    # Confidence: fit RMS (m) that halves it; points for full support.
    rms_scale: float = 0.01
    full_support_points: int = 150
    # A frame is matched with slew encoder readings at most this far from its stamp (s).
    max_joint_gap_s: float = 0.5
    # Frames are processed only when no joint moved more than still_tolerance (rad, m) over the
    # still_window_s before them (0: every frame). The coordinator maps only views at rest, and a
    # moving stereo camera's frames blur; in a yard run perception spent a third of a core on
    # frames taken in motion, on a 2-core host that runs the plant as fast as the stack keeps up.
    still_window_s: float = 0.3
    still_tolerance: float = 0.005
    # Publish logs of at least this confidence (0: every plausible log, however little was seen).
    min_confidence: float = 0.0

    def stride(self, width: int) -> int:
        return max(1, round(width / self.grid_width))

    def __post_init__(self):
        if self.grid_width < 32:
            raise ValueError(f"grid_width must be at least 32, got {self.grid_width}")
        if self.mask_source == "onnx" and not self.onnx_model:
            raise ValueError("mask_source = 'onnx' needs onnx_model (path of the .onnx file)")
        if not 0 < self.min_height < self.max_height:
            raise ValueError("need 0 < min_height < max_height")
        if not 0 <= self.min_log_length <= 12.0:
            raise ValueError(f"min_log_length must be in [0, 12] m (0: off), got {self.min_log_length}")
        if not self.disparity_sigma_px >= 0:
            raise ValueError(f"disparity_sigma_px must not be negative (0: exact depth), got {self.disparity_sigma_px}")
        if not (self.still_window_s >= 0 and self.still_tolerance > 0):
            raise ValueError(f"still_window_s must not be negative and still_tolerance must be positive, "
                             f"got {self.still_window_s}, {self.still_tolerance}")
        if not self.stereo_baseline_m > 0:
            raise ValueError(f"stereo_baseline_m must be positive, got {self.stereo_baseline_m}")
        if not self.noise_k > 0:
            raise ValueError(f"noise_k must be positive, got {self.noise_k}")
        if not 0 < self.min_diameter < self.max_diameter:
            raise ValueError("need 0 < min_diameter < max_diameter")
