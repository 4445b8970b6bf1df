"""Grapple frames as the yard's verify counts them, labelled from the plant's truth: counting data.

The staged bundles (sim/grapple_dataset.py) and the in-process pile grasps (sim/pile_grasps.py)
are counted well (97 % of pile-grasp verify frames), yet the yard's verify counted 16 of 29 loads
of two logs right: its loads differ in ways those generators do not draw. `eval_yard --harvest`
keeps every grapple-camera frame from the end of each "face" motion (the load turned to the
camera, settled) until the coordinator's next motion request, with the plant's truth
segmentation of that frame and the held count nearest in time; each yard writes
`grapple_frames.npz` in models/counting/dataset.py's format. Nothing here is read by the
pipeline: it is the benchmark's harness, as the truth it scores with.
"""
from __future__ import annotations

import bisect
import threading
from pathlib import Path

import numpy as np

from schemas import codec, keys

KEYS = ("grapple_camera", "sim_truth_grapple_segmentation", "sim_truth_grapple", "motion_request",
        "motion_status")


class FaceWindows:
    """Which frame stamps fall where a load faces the camera: from a face request's "done" until
    the next motion request (pure bookkeeping, fed in arrival order)."""

    def __init__(self):
        self.face_ids: set[int] = set()
        self.open_since: float | None = None
        self.windows: list[tuple[float, float]] = []

    def on_request(self, request_id: int, action: str, t: float) -> None:
        self.close(t)
        if action == "face":
            self.face_ids.add(int(request_id))

    def on_status(self, request_id: int, state: str, t: float) -> None:
        if int(request_id) in self.face_ids and state == "done":
            self.open_since = t

    def close(self, t: float) -> None:
        if self.open_since is not None:
            self.windows.append((self.open_since, t))
            self.open_since = None

    def inside(self, t: float) -> bool:
        if self.open_since is not None and t >= self.open_since:
            return True
        return any(a <= t <= b for a, b in self.windows)


def nearest(times: list[float], values: list, t: float, max_gap_s: float):
    """The value whose time is nearest t (times sorted), None when none lies within max_gap_s."""
    k = bisect.bisect_left(times, t)
    best = min((j for j in (k - 1, k) if 0 <= j < len(times)), key=lambda j: abs(times[j] - t), default=None)
    return None if best is None or abs(times[best] - t) > max_gap_s else values[best]


def samples(frames: dict[float, tuple], segmentations: dict[float, np.ndarray], truths: tuple[list, list],
            windows: FaceWindows, max_gap_s: float = 0.25) -> dict[str, np.ndarray] | None:
    """Dataset arrays of the frames inside a face window that have their segmentation and a truth
    count within max_gap_s; frames: stamp -> (rgb, depth); truths: (stamps, (count, opening_cm))."""
    rows = []
    for t in sorted(frames):
        truth = nearest(*truths, t, max_gap_s)
        if not windows.inside(t) or t not in segmentations or truth is None:
            continue
        rgb, depth = frames[t]
        rows.append((rgb, depth, segmentations[t], truth[1], truth[0]))
    if not rows:
        return None
    rgb, depth, labels, opening, count = zip(*rows)
    return {"rgb": np.stack(rgb).astype(np.uint8), "depth": np.stack(depth).astype(np.float32),
            "labels": np.stack(labels).astype(np.uint8), "opening_cm": np.asarray(opening, np.float32),
            "count": np.asarray(count, np.uint8), "facing": np.ones(len(rows), bool),
            "swing_rad": np.zeros(len(rows), np.float32)}


class Harvest:
    """Subscribes to the grapple view, its truth and the motions over the stack's session."""

    def __init__(self, zsession):
        self.lock = threading.Lock()
        self.windows = FaceWindows()
        self.frames: dict[float, tuple] = {}
        self.segmentations: dict[float, np.ndarray] = {}
        self.truth_times: list[float] = []
        self.truth_values: list[tuple[int, float]] = []
        self.malformed: dict[str, int] = {}
        self.last_error = ""
        self._subs = [zsession.declare_subscriber(keys.lookup(name).expr, self._handler(name)) for name in KEYS]

    def _handler(self, name):
        return lambda sample: self.receive(name, sample.payload.to_bytes())

    def receive(self, name: str, payload: bytes) -> None:
        """One payload of key `name`; a malformed one is counted and skipped (said at write)."""
        with self.lock:
            try:
                self.on(name, codec.decode(payload, keys.lookup(name).msgtype))
            except ValueError as exc:     # codec.DecodeError, or an image that is not one
                self.malformed[name] = self.malformed.get(name, 0) + 1
                self.last_error = f"{name}: {exc}"

    def on(self, name: str, msg) -> None:
        t = codec.seconds(msg.header.stamp)
        if name == "motion_request":
            self.windows.on_request(msg.request_id, msg.action, t)
        elif name == "motion_status":
            self.windows.on_status(msg.request_id, msg.state, t)
        elif name == "sim_truth_grapple":
            if self.truth_times and t < self.truth_times[-1]:
                return
            self.truth_times.append(t)
            self.truth_values.append((int(msg.log_count), float(msg.opening_cm)))
        elif name == "grapple_camera" and (self.windows.open_since is not None):
            self.frames[t] = (codec.array_from_image(msg.rgb), codec.array_from_image(msg.depth))
        elif name == "sim_truth_grapple_segmentation" and (self.windows.open_since is not None):
            self.segmentations[t] = codec.array_from_image(msg)

    def write(self, path: Path) -> int:
        """Write the harvested frames (models/counting/dataset.py's .npz); returns how many."""
        for s in self._subs:
            s.undeclare()
        if self.malformed:
            print(f"harvest: malformed messages skipped {self.malformed}; last: {self.last_error}")
        with self.lock:
            arrays = samples(self.frames, self.segmentations, (self.truth_times, self.truth_values), self.windows)
        if arrays is None:
            return 0
        np.savez_compressed(path, **arrays)
        return len(arrays["count"])
