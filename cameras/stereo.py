"""A stereo RGB-D camera as a real one delivers its frames: what a perfect render becomes.

    model = StereoModel.preset("zed2i")            # or "ideal" (no change), or StereoModel(...)
    depth, rgb = model.apply(depth, rgb, camera, rng)   # planar depth (m, NaN = invalid), uint8 RGB
    error = model.extrinsic_error(rng)             # 4x4: true pose = told pose @ error

Depth (left camera the reference, the right one `baseline_m` along +x of the optical frame):
- disparity noise: d = f B / z gets spatially correlated Gaussian noise of `disparity_sigma_px`
  (a unit-variance field smoothed over `noise_correlation_px`), so sigma_z = z^2 sigma_d / (f B);
- occlusion shadow: a pixel the right camera cannot see (something nearer lands on its column
  in the right image) is NaN: a band on the left of each foreground object;
- low texture: where the image's local intensity spread is below `min_texture`, NaN;
- beyond `max_range_m`, NaN; and a `hole_fraction` of pixels at random, NaN;
- flying pixels: at a depth edge, a pixel takes a depth between the two sides.
Colour: exposure gain and white balance drawn per frame around 1, and sensor noise per pixel.
Values and sources: cameras/README.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .frames import rotation_from_rpy
from .pinhole import PinholeCamera

PRESETS = ("zed2i", "ideal")


@dataclass(frozen=True)
class StereoModel:
    name: str = "zed2i"
    baseline_m: float = 0.12
    disparity_sigma_px: float = 0.15
    noise_correlation_px: float = 4.0
    max_range_m: float = 20.0
    hole_fraction: float = 0.03
    min_texture: float = 2.0            # intensity std (0..255) over a 7x7 window
    occlusion_shadow: bool = True
    flying_pixels: bool = True
    edge_jump_m: float = 0.3            # a depth step larger than this is an edge
    exposure_spread: float = 0.15       # gain drawn from 1 +- this (uniform)
    white_balance_spread: float = 0.06  # per-channel gain 1 +- this
    colour_sigma: float = 2.0           # sensor noise, intensity units
    extrinsic_rotation_deg: float = 0.3   # sigma of each axis of the mount calibration error
    extrinsic_translation_m: float = 0.01
    scale: float = 1.0                  # multiplies every noise magnitude (0 = ideal geometry)

    @classmethod
    def preset(cls, name: str, scale: float = 1.0) -> "StereoModel":
        if name == "zed2i":
            return cls(scale=scale)
        if name == "ideal":
            return cls(name="ideal", scale=0.0)
        raise ValueError(f"camera preset must be one of {PRESETS}, got {name!r}")

    def __post_init__(self):
        for field_name in ("baseline_m", "max_range_m", "noise_correlation_px", "edge_jump_m"):
            if not getattr(self, field_name) > 0:
                raise ValueError(f"{field_name} must be positive, got {getattr(self, field_name)}")
        for field_name in ("disparity_sigma_px", "min_texture", "exposure_spread", "white_balance_spread",
                           "colour_sigma", "extrinsic_rotation_deg", "extrinsic_translation_m", "scale"):
            if not getattr(self, field_name) >= 0:
                raise ValueError(f"{field_name} must not be negative, got {getattr(self, field_name)}")
        if not 0.0 <= self.hole_fraction < 1.0:
            raise ValueError(f"hole_fraction must be within [0, 1), got {self.hole_fraction}")

    @property
    def ideal(self) -> bool:
        return self.scale == 0.0

    # --- depth
    def depth_sigma(self, z, fx: float):
        """The depth error's standard deviation at depth z (m), first order."""
        return np.asarray(z, float) ** 2 * self.scale * self.disparity_sigma_px / (fx * self.baseline_m)

    def apply(self, depth: np.ndarray, rgb: np.ndarray, camera: PinholeCamera, rng: np.random.Generator
              ) -> tuple[np.ndarray, np.ndarray]:
        """The frame as the stereo camera would give it (the inputs are not changed)."""
        if self.ideal:
            return depth, rgb
        rgb_out = self.colour(rgb, rng)
        z = np.asarray(depth, np.float64).copy()
        valid = np.isfinite(z) & (z > 0)
        fb = camera.fx * self.baseline_m
        disparity = np.where(valid, fb / np.where(valid, z, 1.0), 0.0)
        invalid = ~valid | (z > self.max_range_m)    # under a pixel or two of disparity: no match
        if self.occlusion_shadow:
            invalid |= occluded_in_right_view(disparity, valid)
        if self.flying_pixels:
            z = flying(z, valid, self.edge_jump_m, rng)
            disparity = np.where(valid, fb / np.where(valid, z, 1.0), 0.0)
        noise = correlated_noise(z.shape, self.noise_correlation_px, rng)
        noisy = disparity + self.scale * self.disparity_sigma_px * noise
        invalid |= noisy <= 0.5 * fb / self.max_range_m   # far beyond range, or behind the camera
        z = np.where(invalid, np.nan, fb / np.where(invalid, 1.0, noisy))
        z[z > self.max_range_m] = np.nan
        if self.min_texture > 0:   # on the scene's own texture: sensor noise matches nothing
            z[low_texture(rgb, self.min_texture * self.scale)] = np.nan
        if self.hole_fraction > 0:
            z[rng.random(z.shape, dtype=np.float32) < min(self.hole_fraction * self.scale, 0.99)] = np.nan
        return z.astype(np.float32), rgb_out

    # --- colour
    def colour(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        s = self.scale
        gain = 1.0 + s * rng.uniform(-self.exposure_spread, self.exposure_spread)
        balance = (1.0 + s * rng.uniform(-self.white_balance_spread, self.white_balance_spread, 3)) * gain
        out = rng.standard_normal(rgb.shape, dtype=np.float32)
        out *= np.float32(s * self.colour_sigma)
        out += rgb * balance.astype(np.float32)[None, None, :]
        return np.clip(np.rint(out, out=out), 0, 255).astype(np.uint8)

    # --- calibration
    def extrinsic_error(self, rng: np.random.Generator) -> np.ndarray:
        """A mount calibration error as a 4x4 transform (true camera pose = told pose @ this)."""
        error = np.eye(4)
        angles = rng.normal(0.0, math.radians(self.extrinsic_rotation_deg) * self.scale, 3)
        error[:3, :3] = rotation_from_rpy(*angles)
        error[:3, 3] = rng.normal(0.0, self.extrinsic_translation_m * self.scale, 3)
        return error


def correlated_noise(shape: tuple[int, int], correlation_px: float, rng: np.random.Generator) -> np.ndarray:
    """Unit-variance Gaussian noise smoothed by a Gaussian of sigma `correlation_px`."""
    white = rng.standard_normal(shape, dtype=np.float32)
    if correlation_px <= 0.5:
        return white.astype(np.float64)
    smooth = cv2.GaussianBlur(white, (0, 0), correlation_px, borderType=cv2.BORDER_REFLECT)
    # the variance of white noise blurred by a normalised Gaussian kernel is 1 / (4 pi sigma^2)
    return smooth.astype(np.float64) * (2.0 * math.sqrt(math.pi) * correlation_px)


def occluded_in_right_view(disparity: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Pixels of the left image that the right camera cannot see: some pixel to their right lands
    left of them in the right image (u - d smaller), so it is in front along that ray."""
    h, w = disparity.shape
    u = np.arange(w, dtype=np.float64)[None, :]
    right_column = np.where(valid, u - disparity, np.inf)
    # the smallest right-image column of any valid pixel strictly to the right, per row
    suffix_min = np.minimum.accumulate(right_column[:, ::-1], axis=1)[:, ::-1]
    beyond = np.concatenate([suffix_min[:, 1:], np.full((h, 1), np.inf)], axis=1)
    return valid & (beyond < right_column)


def flying(z: np.ndarray, valid: np.ndarray, jump_m: float, rng: np.random.Generator) -> np.ndarray:
    """Depth edges get pixels between the two sides, as block matching across an edge gives."""
    kernel = np.ones((3, 3), np.uint8)
    big = np.float32(1e6)
    near = cv2.erode(np.where(valid, z, big).astype(np.float32), kernel, borderType=cv2.BORDER_REPLICATE)
    far = cv2.dilate(np.where(valid, z, -big).astype(np.float32), kernel, borderType=cv2.BORDER_REPLICATE)
    edge = valid & (far - near > jump_m) & (near < big) & (far > -big)
    out = z.copy()
    t = rng.random(int(edge.sum()))
    out[edge] = near[edge] + t * (far[edge] - near[edge])
    return out


def low_texture(rgb: np.ndarray, min_std: float) -> np.ndarray:
    """Where the intensity's standard deviation over a 7x7 window is below min_std."""
    if min_std <= 0:
        return np.zeros(rgb.shape[:2], bool)
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    mean = cv2.blur(grey, (7, 7))
    mean_sq = cv2.blur(grey * grey, (7, 7))
    return np.sqrt(np.maximum(mean_sq - mean * mean, 0.0)) < min_std
