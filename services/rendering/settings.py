"""[rendering] settings."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Settings:
    # Virtual camera: RealSense D435 optics (87 degree horizontal FOV), square image of this size.
    image_size: int = 300
    # Algorithm 1 (4.5.1): start this far above the cuboid centre (3.3), raise by `step` until
    # every Canny edge lies inside the centred inner box, at most `max_height` above the centre.
    start_height: float = 3.0
    step: float = 0.10
    max_height: float = 8.0
    inner_box: int = 220
    canny_low: int = 50
    canny_high: int = 150
    # Camera yaw (4.5.2): dominant log yaw minus camera yaw = yaw_offset (0.79 rad, from the
    # [0.63, 0.88] range where the grasp network was right for every log); off: camera yaw 0.
    align_yaw: bool = True
    yaw_offset: float = 0.79
    # Several views of one pile (their grasps are averaged downstream): extra camera yaws added to
    # the aligned one, e.g. [0.0, -0.12, 0.09] stays within [0.63, 0.88]. [0.0]: one view.
    view_yaw_offsets: list[float] = field(default_factory=lambda: [0.0])
    # Shortening (3.3): each log loses the grapple width plus this fraction of its length
    # (grasps away from the ends, and room for length errors of the segmentation).
    length_margin_fraction: float = 0.10
    # Grapple width (m) taken off each log; 0: the tong width of crane/description.py.
    grapple_width: float = 0.0
    # A log is never shortened below this (m), so short logs stay in the image.
    min_length: float = 0.2
    # The ground plane z = 0 is rendered (as the grasp dataset mostly is); off: NaN background.
    ground: bool = True
    # Render every target_cluster message (besides explicit render_request messages).
    render_on_target: bool = True

    def __post_init__(self):
        if self.image_size < 32:
            raise ValueError(f"image_size must be at least 32, got {self.image_size}")
        if not 0 < self.inner_box <= self.image_size:
            raise ValueError("inner_box must be within 1..image_size")
        if not (self.step > 0 and 0 < self.start_height <= self.max_height):
            raise ValueError("need step > 0 and 0 < start_height <= max_height")
        if not self.view_yaw_offsets:
            raise ValueError("view_yaw_offsets needs at least one value ([0.0] for one view)")
        if not 0 <= self.length_margin_fraction < 1:
            raise ValueError("length_margin_fraction must be within [0, 1)")
