"""The crane camera's pose from the encoder joint states (forward kinematics, never the simulator)."""
from __future__ import annotations

import bisect
import threading

import numpy as np

from schemas import codec


class JointHistory:
    """Recent encoder readings, so a frame gets the camera pose of the instant it was taken."""

    # Kept this long (sim s): a frame waits while the one before it is processed, and on the loaded
    # 2-core host at 3x real time that reached 2.5 s of sim time; with 2 s kept its readings were
    # gone and the frame was refused ("no slew encoder reading": a yard run refused 4 frames so).
    def __init__(self, horizon_s: float = 20.0):
        self.horizon_s = horizon_s
        self._times: list[float] = []
        self._slew: list[float] = []
        self._joints: list[dict[str, float]] = []
        self._lock = threading.Lock()

    def add(self, joint_state) -> None:
        names = list(joint_state.name)
        if "slew" not in names:
            return
        if len(joint_state.position) != len(names):
            raise ValueError("joint_states: positions and names differ in count")
        joints = {n: float(v) for n, v in zip(names, joint_state.position)}
        if not all(np.isfinite(v) for v in joints.values()):
            raise ValueError("joint_states: a position is not finite")
        t = codec.seconds(joint_state.header.stamp)
        with self._lock:
            if self._times and t < self._times[-1]:   # a reset plant goes back in time
                self._times.clear()
                self._slew.clear()
                self._joints.clear()
            self._times.append(t)
            self._slew.append(joints["slew"])
            self._joints.append(joints)
            stale = bisect.bisect_left(self._times, t - self.horizon_s)
            if stale:
                del self._times[:stale], self._slew[:stale], self._joints[:stale]

    def _nearest(self, t: float) -> int:
        """Index of the reading nearest time t (the readings are in time order; one at least)."""
        k = bisect.bisect_left(self._times, t)
        return min((j for j in (k - 1, k) if 0 <= j < len(self._times)), key=lambda j: abs(self._times[j] - t))

    def joints_near(self, t: float) -> dict[str, float]:
        """The reading nearest time t (all joints), {} when there is none."""
        with self._lock:
            if not self._times:
                return {}
            return dict(self._joints[self._nearest(t)])

    def still(self, t: float, window_s: float, tolerance: float) -> bool:
        """No joint moved more than `tolerance` (rad, or m for the telescope) over the `window_s`
        before t, judged from the readings in that window and the last one before it (one reading
        alone: nothing says it moved)."""
        with self._lock:
            lo = bisect.bisect_left(self._times, t - window_s)
            hi = bisect.bisect_right(self._times, t + 1e-6)
            span = self._joints[max(lo - 1, 0):hi]
            if not span:
                return False
            return all(max(r[n] for r in span) - min(r[n] for r in span) <= tolerance
                       for n in span[-1] if all(n in r for r in span))

    def slew_at(self, t: float, max_gap_s: float) -> float | None:
        """Slew interpolated at time t; None when no reading lies within max_gap_s of t."""
        with self._lock:
            if not self._times:
                return None
            k = bisect.bisect_left(self._times, t)
            if 0 < k < len(self._times):
                t0, t1 = self._times[k - 1], self._times[k]
                if t1 - t0 <= 2 * max_gap_s:
                    w = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
                    return self._slew[k - 1] + w * (self._slew[k] - self._slew[k - 1])
            nearest = self._nearest(t)
            if abs(self._times[nearest] - t) > max_gap_s:
                return None
            return self._slew[nearest]


def camera_pose(model, slew: float) -> tuple[np.ndarray, np.ndarray]:
    """(position, rotation) of the optical frame in the base frame; model: crane.kinematics.CraneModel."""
    pose = model.camera_pose({"slew": slew})
    return pose[:3, 3].copy(), pose[:3, :3].copy()
