"""The log-grasping dataset: random log scenes, virtual D435 depth, operator-style grasp labels.

Scenes are built in a local ground frame (z up, ground z = 0) by dropping logs one at a time:
each log's height and pitch come from the geometry of what it lands on (ground or the logs
already there), so a log on top rests on the ones below (no physics engine). Depth is rendered
with `cameras.virtual` (the renderer the virtual rendering service uses) from a nadir camera
3-5 m above the pile, then D435-like noise and missing-depth holes are added.

Labels, as an operator picks a pile:
- only *top* logs (no other log rests on them) are graspable;
- parallel top logs at the same height that fit in the open jaw together (their span across at
  most JAW_FIT_M) form one group and get one rectangle: a grasp that lifts several parallel logs
  at once is valid;
- the open jaw must fit between the neighbours: a grasp centre is kept only where no other log
  stands up above the group's top (by JAW_STANDS_UP_M) inside the tongs' sweep (JAW_OPENING_M
  across, the fingers' JAW_SPAN_M along the axis); a group with no such place is split into its
  logs, and a log with none gets no label.
The rectangle covers where the grasp centre may go: along the log axis the stretch all its logs
share once each log loses the tong width and 10 % of its length (the shortening of thesis 3.3,
which keeps grasps off the log ends), cut to where the jaw fits; across the logs the whole group.
Its length side runs along the log axis (the grapple closes across the logs), its width spans the
group.
Angle convention: `models.grasp.metrics` (counter-clockwise from image right, image y up); with
a nadir camera of yaw psi_c (cameras.look_down_pose) a log of world yaw psi has image angle
psi - psi_c (mod pi), and the grasp service inverts exactly that.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from cameras import Cylinders, PinholeCamera, d435_depth, look_down_pose, render_depth

from .metrics import rectangle_corners

TONG_WIDTH_M = 0.22          # crane/description.py GrappleGeometry.tong_width
JAW_OPENING_M = 1.0          # the tongs open this far for a grasp ([trajectory] grasp_opening_cm)
JAW_FIT_M = JAW_OPENING_M - 2 * 0.05   # what fits between the open tips, 5 cm each side to come down
JAW_STANDS_UP_M = 0.05       # a neighbour whose top is this much above the group's blocks the tongs
JAW_SPAN_M = 0.76            # the interleaved fingers along the hinge axis (GrappleGeometry)
JAW_STEP_M = 0.02            # grasp centres tried along the axis
SCENE_KINDS = ("single", "parallel", "crossed", "stacked", "pile")
SCENE_WEIGHTS = (0.15, 0.2, 0.2, 0.2, 0.25)
MAX_RECTS = 16               # per image, padded with NaN in the stored arrays


@dataclass
class Scene:
    """Logs in the ground frame, in drop order, with what each one rests on."""
    centres: list = field(default_factory=list)     # (3,) each
    yaws: list = field(default_factory=list)
    pitches: list = field(default_factory=list)
    lengths: list = field(default_factory=list)
    diameters: list = field(default_factory=list)
    supports: list = field(default_factory=list)    # set of the logs each log lies on or over

    def __len__(self) -> int:
        return len(self.centres)

    def axis(self, i: int) -> np.ndarray:
        cp, sp = math.cos(self.pitches[i]), math.sin(self.pitches[i])
        return np.array([math.cos(self.yaws[i]) * cp, math.sin(self.yaws[i]) * cp, -sp])

    def cylinders(self) -> Cylinders:
        rpy = np.c_[np.zeros(len(self)), self.pitches, self.yaws]
        return Cylinders.from_rpy(np.array(self.centres), rpy, self.lengths, self.diameters)

    def drop(self, x: float, y: float, yaw: float, length: float, diameter: float,
             max_pitch: float = math.radians(30)) -> int:
        """Lay a log with this plan position and yaw on the ground / the logs below; returns its index.

        The log's axis height is sampled along its length from what is underneath (treating the
        new log as locally horizontal); the log then rests on the upper concave envelope of that
        profile at its centre: the lowest line above every sample at the centre, which is where
        a rigid log supported at two points (or balanced on one) settles.
        """
        r = diameter / 2
        s = np.linspace(-length / 2, length / 2, 41)
        direction = np.array([math.cos(yaw), math.sin(yaw)])
        samples = np.array([x, y]) + s[:, None] * direction
        heights = [np.full(s.shape, r)]                 # the ground holds the axis at r
        for i in range(len(self)):
            closest, d, ri = self._nearest_on_axis(i, samples)
            touch = d < r + ri
            heights.append(np.where(touch, closest[:, 2] + np.sqrt(np.maximum((r + ri) ** 2 - d ** 2, 0)), -np.inf))
        heights = np.array(heights)
        need = heights.max(axis=0)
        centre_k = len(s) // 2
        best, slope = need[centre_k], 0.0
        left, right = np.arange(centre_k), np.arange(centre_k + 1, len(s))
        sa, sb = s[left][:, None], s[right][None, :]
        ha, hb = need[left][:, None], need[right][None, :]
        interp = ha + (hb - ha) * (-sa) / (sb - sa)
        k = np.unravel_index(np.argmax(interp), interp.shape)
        if interp[k] > best:
            best, slope = float(interp[k]), float((hb[0, k[1]] - ha[k[0], 0]) / (sb[0, k[1]] - sa[k[0], 0]))
        slope = max(-math.tan(max_pitch), min(math.tan(max_pitch), slope))
        self.supports.append(self._covered_by(best + slope * s, samples, r))
        self.centres.append(np.array([x, y, best]))
        self.yaws.append(yaw)
        self.pitches.append(-math.atan(slope))         # Ry(pitch) tips the +x end down for pitch > 0
        self.lengths.append(length)
        self.diameters.append(diameter)
        return len(self) - 1

    def _nearest_on_axis(self, i: int, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """For plan points `samples`: the nearest points (in plan) on log i's axis, their plan
        distances, and log i's radius."""
        c, a, half = np.asarray(self.centres[i]), self.axis(i), self.lengths[i] / 2
        u = np.clip(((samples - c[:2]) @ a[:2]) / max(float(a[:2] @ a[:2]), 1e-9), -half, half)
        closest = c + u[:, None] * a
        return closest, np.linalg.norm(samples - closest[:, :2], axis=1), self.diameters[i] / 2

    def _covered_by(self, axis_z: np.ndarray, samples: np.ndarray, r: float) -> set[int]:
        """The logs a new log (axis heights `axis_z` over plan points `samples`, radius r) lies on:
        those it touches from above, the contact more than 30 degrees up from horizontal. A log
        touching it side by side on the ground (a parallel neighbour a degree or two off) stays
        a top log."""
        covered = set()
        for i in range(len(self)):
            closest, d, ri = self._nearest_on_axis(i, samples)
            dz = axis_z - closest[:, 2]
            contact = np.hypot(d, dz) <= r + ri + 0.02
            if np.any(contact & (dz > 0.5 * (r + ri))):
                covered.add(i)
        return covered


def _log_size(rng: np.random.Generator) -> tuple[float, float]:
    return float(rng.uniform(1.5, 4.0)), float(rng.uniform(0.12, 0.40))


def _parallel_row(scene: Scene, rng, n: int, yaw: float, lateral0: float = 0.0, touching_p: float = 0.75):
    """n logs side by side across `yaw`, mostly touching; returns their lateral offsets."""
    across = np.array([-math.sin(yaw), math.cos(yaw)])
    along = np.array([math.cos(yaw), math.sin(yaw)])
    offset, prev_r, offsets, log_yaw = lateral0, None, [], yaw
    for _ in range(n):
        length, diameter = _log_size(rng)
        r = diameter / 2
        touching = prev_r is not None and rng.random() < touching_p
        if prev_r is not None:
            offset += prev_r + r + (0.0 if touching else rng.uniform(0.05, 0.6))
        # a touching log lies along its neighbour (a skewed one would ride up its flank here,
        # where a real one is pushed aside); a free one is a little off
        if not touching:
            log_yaw = yaw + rng.normal(0, math.radians(1.5))
        xy = offset * across + rng.uniform(-0.3, 0.3) * along
        scene.drop(xy[0], xy[1], log_yaw, length, diameter)
        offsets.append(offset)
        prev_r = r
    return offsets


def sample_scene(rng: np.random.Generator, kind: str) -> Scene:
    scene = Scene()
    yaw = float(rng.uniform(-math.pi, math.pi))
    if kind == "single":
        scene.drop(0.0, 0.0, yaw, *_log_size(rng))
    elif kind == "parallel":
        _parallel_row(scene, rng, int(rng.integers(2, 6)), yaw)
    elif kind == "crossed":
        scene.drop(0.0, 0.0, yaw, *_log_size(rng))
        for _ in range(int(rng.integers(1, 3))):
            cross = yaw + rng.choice([-1, 1]) * rng.uniform(math.radians(30), math.radians(90))
            length, diameter = _log_size(rng)
            shift = rng.uniform(-0.35, 0.35) * length        # off-centre: one end drops to the ground
            along = np.array([math.cos(cross), math.sin(cross)])
            xy = rng.uniform(-0.3, 0.3, 2) - shift * along
            scene.drop(xy[0], xy[1], cross, length, diameter)
    elif kind == "stacked":
        offsets = _parallel_row(scene, rng, int(rng.integers(2, 5)), yaw, touching_p=1.0)
        across = np.array([-math.sin(yaw), math.cos(yaw)])
        grooves = [(a + b) / 2 for a, b in zip(offsets, offsets[1:])]
        for g in rng.permutation(grooves)[: int(rng.integers(1, len(grooves) + 1))]:
            xy = g * across + rng.uniform(-0.3, 0.3) * np.array([math.cos(yaw), math.sin(yaw)])
            scene.drop(xy[0], xy[1], yaw + rng.normal(0, math.radians(2)), *_log_size(rng))
    elif kind == "pile":
        for _ in range(int(rng.integers(4, 13))):
            xy = rng.uniform(-0.9, 0.9, 2)
            scene.drop(xy[0], xy[1], yaw + rng.normal(0, math.radians(25)), *_log_size(rng))
    else:
        raise ValueError(f"unknown scene kind {kind!r}; choose from {SCENE_KINDS}")
    return scene


@dataclass(frozen=True)
class WorldGrasp:
    """A labelled grasp in the ground frame: centre on top of the logs, log-axis yaw, extents."""
    centre: np.ndarray   # (3,)
    yaw: float           # direction of the log axis (the tongs close across it), modulo pi
    length: float        # metres along the axis
    width: float         # metres across the group
    logs: tuple[int, ...]


def _parallel_in_jaw(scene: Scene, i: int, j: int) -> bool:
    """Parallel, at the same height, overlapping along their axes, and both inside the open jaw."""
    if abs((scene.yaws[i] - scene.yaws[j] + math.pi / 2) % math.pi - math.pi / 2) > math.radians(8):
        return False
    ci, cj = scene.centres[i], scene.centres[j]
    ri, rj = scene.diameters[i] / 2, scene.diameters[j] / 2
    if abs(ci[2] - cj[2]) > 0.5 * min(ri, rj) + 0.02:
        return False
    a = np.array([math.cos(scene.yaws[i]), math.sin(scene.yaws[i])])
    rel = (cj - ci)[:2]
    lateral = abs(a[0] * rel[1] - a[1] * rel[0])
    along = abs(a @ rel)
    return lateral + ri + rj <= JAW_FIT_M and along < (scene.lengths[i] + scene.lengths[j]) / 2 - 0.5


def graspable_groups(scene: Scene) -> list[list[int]]:
    """Top logs (no log lies on or over them), grouped when parallel, at the same height and
    inside the open jaw together."""
    covered = set().union(*scene.supports) if len(scene) else set()
    top = [i for i in range(len(scene)) if i not in covered]
    parent = {i: i for i in top}

    def root(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for a_idx, i in enumerate(top):
        for j in top[a_idx + 1:]:
            if _parallel_in_jaw(scene, i, j):
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in top:
        groups.setdefault(root(i), []).append(i)
    return list(groups.values())


def world_grasps(scene: Scene) -> list[WorldGrasp]:
    grasps = []
    for group in graspable_groups(scene):
        grasp = _group_grasp(scene, group)
        if grasp is None and len(group) > 1:   # not together: each log alone, its partners neighbours
            grasps.extend(g for g in (_group_grasp(scene, [i]) for i in group) if g is not None)
        elif grasp is not None:
            grasps.append(grasp)
    return grasps


def _group_grasp(scene: Scene, group: list[int]) -> WorldGrasp | None:
    """The group's grasp rectangle, or None where the logs barely overlap, do not fit in the jaw
    together, or the jaw fits nowhere between the neighbours."""
    ref = group[0]
    yaw = scene.yaws[ref]
    a = np.array([math.cos(yaw), math.sin(yaw)])
    n = np.array([-a[1], a[0]])
    lo, hi, lat_lo, lat_hi = -math.inf, math.inf, math.inf, -math.inf
    for i in group:
        c = scene.centres[i][:2] - scene.centres[ref][:2]
        half = (0.9 * scene.lengths[i] * math.cos(scene.pitches[i]) - TONG_WIDTH_M) / 2
        mid = float(a @ c)
        lo, hi = max(lo, mid - half), min(hi, mid + half)
        lat = float(n @ c)
        lat_lo = min(lat_lo, lat - scene.diameters[i] / 2)
        lat_hi = max(lat_hi, lat + scene.diameters[i] / 2)
    if (len(group) > 1 and hi - lo < TONG_WIDTH_M) or lat_hi - lat_lo > JAW_FIT_M:
        return None
    lat_mid = (lat_lo + lat_hi) / 2
    free = _jaw_free_stretch(scene, group, scene.centres[ref][:2], a, n, lat_mid, lo, hi)
    if free is None:
        return None
    lo, hi = free
    s_mid = (lo + hi) / 2
    xy = scene.centres[ref][:2] + s_mid * a + lat_mid * n
    top_z = max(_axis_height(scene, i, xy) + scene.diameters[i] / 2 for i in group)
    return WorldGrasp(np.array([xy[0], xy[1], top_z]), (yaw + math.pi / 2) % math.pi - math.pi / 2,
                      hi - lo, lat_hi - lat_lo, tuple(group))


def _jaw_free_stretch(scene: Scene, group: list[int], origin, a, n, lat_mid: float, lo: float, hi: float,
                      ) -> tuple[float, float] | None:
    """The longest stretch [lo', hi'] of grasp centres along the axis (metres from `origin`) where
    no log outside the group stands up above the group's top inside the open jaw (the tongs would
    land on it; a neighbour as high as the group lets the tips slide down the groove beside it);
    None if there is none (or it is shorter than one step)."""
    floor = max(float(scene.centres[i][2]) + scene.diameters[i] / 2 for i in group) + JAW_STANDS_UP_M
    blocked_at = []
    for j in range(len(scene)):
        if j in group:
            continue
        c, axis, rj = np.asarray(scene.centres[j]), scene.axis(j), scene.diameters[j] / 2
        t = np.linspace(-scene.lengths[j] / 2, scene.lengths[j] / 2, 41)
        points = c + t[:, None] * axis
        up = points[:, 2] + rj > floor
        rel = points[:, :2] - origin
        along, across = rel @ a, rel @ n
        inside = up & (np.abs(across - lat_mid) <= JAW_OPENING_M / 2 + rj)
        blocked_at.extend(along[inside].tolist())
    centres = np.arange(lo, hi + 1e-9, JAW_STEP_M)
    if not len(centres):
        return None
    blocked = np.zeros(len(centres), bool)
    for b in blocked_at:
        blocked |= np.abs(centres - b) <= JAW_SPAN_M / 2 + JAW_STEP_M / 2
    best, start = None, None
    for k, bad in enumerate(list(blocked) + [True]):
        if not bad and start is None:
            start = k
        elif bad and start is not None:
            if best is None or k - start > best[1] - best[0]:
                best = (start, k)
            start = None
    if best is None or best[1] - best[0] < 2:
        return None
    return float(centres[best[0]]), float(centres[best[1] - 1])


def _axis_height(scene: Scene, i: int, xy) -> float:
    """Height of log i's axis above the plan point xy (its pitch taken into account)."""
    a = scene.axis(i)
    c = scene.centres[i]
    s = float((np.asarray(xy) - c[:2]) @ a[:2]) / max(float(a[:2] @ a[:2]), 1e-9)
    return float(c[2] + s * a[2])


def image_rectangles(grasps: list[WorldGrasp], camera: PinholeCamera, position, rotation,
                     camera_yaw: float, labels: np.ndarray | None = None) -> np.ndarray:
    """(K, 5) rectangles (cx, cy, angle, length, width) in pixels of the grasps whose centre is in
    view (and, given the renderer's label image, on one of the grasp's own logs)."""
    rects = []
    for g in grasps:
        p = (g.centre - position) @ rotation
        if p[2] <= 0.1:
            continue
        u, v = camera.project(p)[0]
        if not (0 <= u < camera.width and 0 <= v < camera.height):
            continue
        if labels is not None and int(labels[int(v), int(u)]) not in g.logs:
            continue
        scale = camera.fx / p[2]
        angle = (g.yaw - camera_yaw + math.pi / 2) % math.pi - math.pi / 2
        rects.append((u, v, angle, g.length * scale, g.width * scale))
    return np.array(rects, dtype=np.float32).reshape(-1, 5)


# --- sensor model -------------------------------------------------------------------------------

def d435_noise(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """D435-like degradation: depth-squared noise, correlated ripple, edge dropout and holes (NaN)."""
    out = depth.astype(np.float32).copy()
    h, w = out.shape
    valid = np.isfinite(out)
    z = np.where(valid, out, 0)
    k = rng.uniform(0.001, 0.004)                              # sigma = k z^2 (~1-4 cm at 3 m)
    ripple = cv2.resize(rng.normal(0, 1, (h // 15, w // 15)).astype(np.float32), (w, h),
                        interpolation=cv2.INTER_CUBIC)
    out = out + (k * z * z * (0.6 * rng.normal(0, 1, out.shape) + 0.8 * ripple)).astype(np.float32)
    # stereo shadows: returns go missing at depth discontinuities
    grad = cv2.morphologyEx(np.where(valid, out, 0).astype(np.float32), cv2.MORPH_GRADIENT, np.ones((3, 3)))
    edges = (grad > 0.08) & (rng.random(out.shape) < rng.uniform(0.2, 0.7))
    holes = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(0, 12))):
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(1, 10)), int(rng.integers(1, 10)))
        cv2.ellipse(holes, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    speckle = rng.random(out.shape) < rng.uniform(0.0, 0.01)
    out[edges | holes.astype(bool) | speckle] = np.nan
    return out


# --- training maps and network input ------------------------------------------------------------

def normalise_depth(depth: np.ndarray) -> np.ndarray:
    """Network input from planar depth (GG-CNN style): holes filled with the farthest valid depth,
    mean removed, clipped to [-1, 1]. All-NaN input raises ValueError."""
    depth = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(depth)
    if not valid.any():
        raise ValueError("depth image has no valid pixel")
    filled = np.where(valid, depth, depth[valid].max())
    return np.clip(filled - filled.mean(), -1.0, 1.0).astype(np.float32)


def draw_maps(rects: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quality, cos 2θ and sin 2θ maps from rectangles, as GG-CNN draws them: quality 1 on the
    rectangle's central part (full length along the log, the middle half of its width, at least
    3 px), the angle's cos/sin there, zero elsewhere."""
    q = np.zeros(shape, np.float32)
    cos2 = np.zeros(shape, np.float32)
    sin2 = np.zeros(shape, np.float32)
    for cx, cy, angle, length, width in np.asarray(rects, dtype=float).reshape(-1, 5):
        if not np.isfinite(cx):
            continue
        corners = rectangle_corners((cx, cy, angle, length, max(width / 2, 3.0)))
        mask = np.zeros(shape, np.uint8)
        cv2.fillConvexPoly(mask, np.round(corners * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        m = mask.astype(bool)
        q[m], cos2[m], sin2[m] = 1.0, math.cos(2 * angle), math.sin(2 * angle)
    return q, cos2, sin2


def augment(depth: np.ndarray, rects: np.ndarray, rng: np.random.Generator,
            max_zoom: float = 1.25, max_shift: float = 30.0):
    """Random rotation (any angle), zoom (1/max_zoom..max_zoom) and crop offset (+-max_shift px)
    applied to a normalised depth image and its rectangles alike."""
    h, w = depth.shape[:2]
    alpha = float(rng.uniform(-180, 180))
    zoom = float(math.exp(rng.uniform(-math.log(max_zoom), math.log(max_zoom))))
    shift = rng.uniform(-max_shift, max_shift, 2)
    m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), alpha, zoom)   # counter-clockwise on screen
    m[:, 2] += shift
    out = cv2.warpAffine(depth, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    rects = np.array(rects, dtype=np.float32).reshape(-1, 5).copy()
    ok = np.isfinite(rects[:, 0])
    centres = np.c_[rects[ok, :2], np.ones(ok.sum())] @ m.T
    rects[ok, :2] = centres
    rects[ok, 2] = (rects[ok, 2] + math.radians(alpha) + math.pi / 2) % math.pi - math.pi / 2
    rects[ok, 3:5] *= zoom
    inside = ok & (rects[:, 0] >= 0) & (rects[:, 0] < w) & (rects[:, 1] >= 0) & (rects[:, 1] < h)
    rects[~inside] = np.nan
    return out, rects


# --- one sample ----------------------------------------------------------------------------------

@dataclass
class Sample:
    depth: np.ndarray        # (H, W) float32 metres, NaN holes
    rects: np.ndarray        # (K, 5) image rectangles
    kind: str
    camera_height: float
    camera_yaw: float


def make_sample(rng: np.random.Generator, camera: PinholeCamera | None = None, kind: str | None = None,
                noise: bool = True) -> Sample:
    """One random scene, rendered and labelled; retried until a grasp centre is in view."""
    camera = camera or d435_depth()
    while True:
        k = kind or str(rng.choice(SCENE_KINDS, p=SCENE_WEIGHTS))
        scene = sample_scene(rng, k)
        centres = np.array(scene.centres)
        lo, hi = centres.min(axis=0), centres.max(axis=0)
        target = (lo + hi) / 2 + np.r_[rng.uniform(-0.4, 0.4, 2), 0.0]
        height = float(rng.uniform(3.0, 5.0))
        yaw = float(rng.uniform(-math.pi, math.pi))
        position, rotation = look_down_pose(target, height, yaw)
        ground = rng.random() < 0.8
        depth, labels = render_depth(camera, position, rotation, scene.cylinders(), ground=ground,
                                     return_labels=True)
        rects = image_rectangles(world_grasps(scene), camera, position, rotation, yaw, labels)
        if len(rects):
            break
    if noise:
        depth = d435_noise(depth, rng)
    return Sample(depth, rects, k, height, yaw)


def pad_rects(rects: np.ndarray, n: int = MAX_RECTS) -> np.ndarray:
    out = np.full((n, 5), np.nan, np.float32)
    rects = np.asarray(rects, np.float32).reshape(-1, 5)[:n]
    out[: len(rects)] = rects
    return out
