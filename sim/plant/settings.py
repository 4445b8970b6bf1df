"""Settings of the plant ([plant] and [cameras] in config/sim.toml); defaults documented here."""
from __future__ import annotations

from dataclasses import dataclass

from cameras.stereo import PRESETS
from models.counting.inputs import FRAME_SIZE


@dataclass(frozen=True)
class PlantSettings:
    physics_hz: float = 240.0         # pybullet step rate
    speed: float = 1.0                # 1.0 real time, 2.0 twice as fast, 0 = as fast as possible
    seed: int = 0                     # makes a run repeatable (scene randomisation, colours)
    scene: str = "single_log"         # scene file, committed scene name, Table 4.3 config, random:<seed>
    settle_s: float = 1.5             # physics time given to a new scene to settle, crane at home
    direct: bool = False              # no CAN: follow joint_setpoints / grapple_command from Zenoh
    clock_hz: float = 100.0           # loader/sim/clock rate (sim time)
    truth_hz: float = 5.0             # sim_truth_logs / _grapple rate (sim time)
    joints_truth_hz: float = 50.0     # sim_truth_joints rate (sim time)
    can_update_hz: float = 240.0      # how often the encoders get the measured joints
    # Logs: dry red pine, 420-500 kg/m^3 (thesis 4.1.3).
    log_density: float = 450.0
    # Coulomb friction of each pair in contact: wood on wood (handbooks give 0.25-0.5 for clean
    # dry wood), on the gravel, on the tongs' serrated steel jaws (and the head), and on the
    # bunk's steel. Bullet multiplies the two bodies' coefficients of a contact, so the plant sets
    # each body's from these pairs (body_frictions); read as the bodies' own values, as until
    # December 2026, they gave wood on the gravel 0.42, in the tongs 0.6 and on the bunk 0.3.
    # Wood on wood stays at what it was then: at 0.45 and 0.6 the tongs squeezed Table 4.3's
    # parallel pair apart (5 and 3 of 15 in-process replays held a log, 14 of 15 at 0.36).
    log_friction: float = 0.36
    ground_friction: float = 0.7
    tong_friction: float = 1.0
    bunk_friction: float = 0.5
    # Steel on gravel, the tongs' tips on the ground. None: what the product rule gives, tong x
    # ground / wood on wood (1.94), as in every benchmark so far. 0.7 (what it was while the grasp
    # motions were tuned, before the pair values) held the same 58 of 60 Table 4.4 replays and put
    # 81 of 86 logs in the bunk (82 at 1.94): not yet run in the yard.
    tong_ground_friction: float | None = None
    # Rolling resistance (m, Bullet's rollingFriction) of wood on wood; on the gravel it is this
    # times ground_friction / (2 log_friction): 0.023 (0.014 until the pair rule). (Below 0.024
    # here the bottom logs of 3-log piles rolled apart under the top log.)
    rolling_friction: float = 0.024
    solver_iterations: int = 60
    # PD gains of pybullet's position motors (normalised), for the actuated joints.
    position_gain: float = 0.3
    velocity_gain: float = 1.0

    def __post_init__(self):
        _positive(self, "physics_hz", "clock_hz", "can_update_hz", "log_density", "position_gain",
                  "velocity_gain")
        _not_negative(self, "speed", "settle_s", "truth_hz", "joints_truth_hz", "log_friction",
                      "ground_friction", "tong_friction", "bunk_friction", "rolling_friction")
        if self.tong_ground_friction is not None and not self.tong_ground_friction > 0:
            raise ValueError(f"tong_ground_friction must be positive (or None), got {self.tong_ground_friction}")
        if not self.log_friction > 0:
            raise ValueError(f"log_friction must be positive (the other pairs are divided by it), got {self.log_friction}")
        if self.solver_iterations < 1:
            raise ValueError(f"solver_iterations must be at least 1, got {self.solver_iterations}")


@dataclass(frozen=True)
class CameraSettings:
    crane_rate_hz: float = 5.0        # crane ZED 2i frames per second of sim time (0 = off)
    width: int = 640                  # crane camera resolution; the real ZED 2i runs 1280x720
    height: int = 360
    grapple_rate_hz: float = 5.0      # grapple view frames per second of sim time (0 = off)
    grapple_size: int = FRAME_SIZE    # grapple view pixels a side: what the counting networks take
    grapple_window_m: float = 2.2     # metric width of the crop around the grapple centre
    renderer: str = "tiny"            # "tiny" (CPU TinyRenderer) or "egl" (pybullet EGL plugin)
    render_far_m: float = 40.0        # far clip plane of the renderer
    # What the cameras' frames go through (cameras/stereo.py): "zed2i" (depth noise growing with
    # the square of range, holes, flying pixels, colour noise, a mount calibration error) or
    # "ideal" (the render as it is); noise_scale multiplies every noise magnitude of zed2i.
    preset: str = "ideal"
    noise_scale: float = 1.0
    # zed2i: cast the scene's sun shadows (TinyRenderer renders twice: about 1.7x the time)
    shadows: bool = False

    def __post_init__(self):
        _positive(self, "width", "height", "grapple_size", "grapple_window_m", "render_far_m")
        _not_negative(self, "crane_rate_hz", "grapple_rate_hz", "noise_scale")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, got {self.preset!r}")
        if self.renderer not in ("tiny", "egl"):
            raise ValueError(f"renderer must be 'tiny' or 'egl', got {self.renderer!r}")


def _positive(settings, *names: str) -> None:
    for name in names:
        if not getattr(settings, name) > 0:
            raise ValueError(f"{name} must be positive, got {getattr(settings, name)}")


def _not_negative(settings, *names: str) -> None:
    for name in names:
        if not getattr(settings, name) >= 0:
            raise ValueError(f"{name} must not be negative, got {getattr(settings, name)}")


# the name every service settings module exports (tests/test_config_file.py)
Settings = PlantSettings
