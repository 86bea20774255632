"""Object detection from depth and instance segmentation: back-projected points, an oriented box per object.

Each instance mask of a `sim.sensors.CameraFrame` (car or pedestrian, never an agent id) is back-projected
with its depth into world points. A car's footprint comes from the points of its lower body (the chassis
band, below the bonnet top and above the sills): the heading by L-shape fitting (the rotation whose
box edges the points hug most closely, Zhang et al. 2017's closeness criterion) and the box from the
known class dimensions anchored on the faces that are really seen. A face counts as seen when the mask
is not cut there: mask pixels next to the image border, or left or right of a nearer non-ground surface
(an occluder; one above or below hides height, not extent), mark a cut, and an end of the box with a cut near it is not used as an anchor. Which axis
is the length and which end is the front stay ambiguous for a car seen end-on or half hidden, so a
detection carries every (axis, direction) hypothesis with a score; the tracker picks the one its track
continues (`predictor.mot`), a new track the best scored. The front/back cue is the cabin: it sits
0.45 m from the rear bumper and 1.35 m from the front bumper of the known car body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter

from sim.sensors import CAR, PEDESTRIAN, CameraFrame


@dataclass(frozen=True)
class DetectorParams:
    """Limits and the known class geometry (the simulator's car body, `sim.car.CarParams`)."""

    max_range: float = 60.0  # [m] horizontal distance from the camera
    min_pixels: int = 25  # [px] smaller masks are not detected
    car_length: float = 4.5  # [m]
    car_width: float = 1.8  # [m]
    rear_overhang: float = 0.9  # [m] rear bumper to the rear axle (the reported point)
    band_low: float = 0.3  # [m] lower body band used for the footprint (above the sills)
    band_high: float = 0.85  # [m] (below the bonnet top, 0.925 m)
    cabin_low: float = 1.0  # [m] points above this are the cabin
    cabin_rear_gap: float = 0.45  # [m] rear bumper to the cabin
    cabin_front_gap: float = 1.35  # [m] front bumper to the cabin
    ped_size: float = 0.6  # [m] pedestrian footprint (square)
    ped_radius: float = 0.2  # [m] body radius: the visible surface is this much nearer than the axis
    max_points: int = 1500  # points used for the heading fit (a deterministic subsample)
    depth_smooth: int = 0  # [px] window of the in-mask depth averaging for a noisy depth sensor (0: off)

    def __post_init__(self) -> None:
        for name in ("max_range", "car_length", "car_width", "ped_size"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"DetectorParams.{name} = {v!r}; expected a finite value > 0 [m]")
        if int(self.min_pixels) != self.min_pixels or self.min_pixels < 1:
            raise ValueError(f"DetectorParams.min_pixels = {self.min_pixels!r}; expected an integer >= 1 [px]")


@dataclass(frozen=True)
class Box:
    """One pose hypothesis of a detected object (world frame).

    x, y is the reference point: a car's rear-axle centre (as in tracks.csv), a pedestrian's centre;
    cx, cy the footprint's centre (the same for a pedestrian).
    """

    x: float  # [m]
    y: float  # [m]
    cx: float  # [m]
    cy: float  # [m]
    yaw: float  # [rad] NaN where unknown (pedestrians)
    length: float  # [m]
    width: float  # [m]
    score: float  # lower is more likely


@dataclass(frozen=True)
class BoxDetection:
    """One detected object: its class and pose hypotheses, best first."""

    kind: int  # sim.sensors.CAR or PEDESTRIAN
    hypotheses: tuple[Box, ...]
    pixels: int  # [px] mask size
    truncated: bool  # the mask touches the image border
    occluded: bool  # the mask borders a nearer object

    @property
    def best(self) -> Box:
        return self.hypotheses[0]


def _cuts(frame: CameraFrame, label: int, r0: int, r1: int, c0: int, c1: int
          ) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """The instance's pixels in the crop rows r0:r1, cols c0:c1 and where its mask is cut.

    Returns:
        (mask (h, w) bool, cut (h, w) bool: left or right of a nearer non-ground surface, or at the image
        border; truncated (touches the border), occluded (a nearer surface beside it on any side)).
    """
    h, w = frame.instance.shape
    R0, R1, C0, C1 = max(r0 - 1, 0), min(r1 + 1, h), max(c0 - 1, 0), min(c1 + 1, w)
    inst = frame.instance[R0:R1, C0:C1]
    depth = frame.depth[R0:R1, C0:C1].astype(float)
    rows, cols = np.mgrid[R0:R1, C0:C1]
    z = frame.points_world(rows.ravel(), cols.ravel())[:, 2].reshape(inst.shape)
    mask = inst == label
    solid = z > 0.15  # not the road: the ground in front of a car is nearer but hides nothing
    side = np.zeros(inst.shape, bool)  # occluded from the left or right: the footprint's extent is cut there
    above = np.zeros(inst.shape, bool)  # from above or below: the extents are not cut
    for axis, shift, out in ((1, 1, side), (1, -1, side), (0, 1, above), (0, -1, above)):
        n_depth = np.roll(depth, shift, axis)
        out |= (np.roll(inst, shift, axis) != label) & np.roll(solid, shift, axis) & (n_depth < depth - 0.3)
    for a in (side, above):
        a[[0, -1], :] = False  # rolled-in rows and columns
        a[:, [0, -1]] = False
        a &= mask
    border = mask & ((rows <= 1) | (rows >= h - 2) | (cols <= 1) | (cols >= w - 2))
    sl = (slice(r0 - R0, r1 - R0), slice(c0 - C0, c1 - C0))
    return mask[sl], (side | border)[sl], bool(border.any()), bool(side.any() or above.any())


def _closeness_yaw(xy: np.ndarray) -> float:
    """Heading (mod pi/2) [rad] of the rectangle whose edges the 2-D points hug most (closeness criterion)."""

    def score(th: np.ndarray) -> np.ndarray:
        c, s = np.cos(th), np.sin(th)
        a = xy[:, 0:1] * c + xy[:, 1:2] * s  # (N, K)
        b = -xy[:, 0:1] * s + xy[:, 1:2] * c
        da = np.minimum(a.max(0) - a, a - a.min(0))
        db = np.minimum(b.max(0) - b, b - b.min(0))
        return (1.0 / np.maximum(np.minimum(da, db), 0.02)).sum(0)

    coarse = np.radians(np.arange(0.0, 90.0, 2.0))
    th0 = coarse[int(np.argmax(score(coarse)))]
    fine = th0 + np.radians(np.arange(-2.0, 2.01, 0.1))
    s = score(fine)
    return float(fine[s >= s.max() * (1 - 1e-3)].mean())  # the middle of a plateau (points all within the floor)


def _place(lo: float, hi: float, cam: float, size: float, cut_lo: bool, cut_hi: bool) -> float:
    """Centre along one axis [m] of a box of `size` whose points span [lo, hi]: anchored on a seen face.

    The face towards the camera is the anchor unless the mask is cut there (then the far end, if it is
    not cut); a box seen whole along the axis, or cut at both ends, is centred on its points.
    """
    if hi - lo >= size:
        return 0.5 * (lo + hi)
    near_lo = cam <= 0.5 * (lo + hi)
    near_cut, far_cut = (cut_lo, cut_hi) if near_lo else (cut_hi, cut_lo)
    if not near_cut:
        return lo + 0.5 * size if near_lo else hi - 0.5 * size
    if not far_cut:
        return hi - 0.5 * size if near_lo else lo + 0.5 * size
    return 0.5 * (lo + hi)


def _cut_ends(cut: np.ndarray, lo: float, hi: float) -> tuple[bool, bool]:
    """Whether cut points (their coordinates along one axis) lie at the low and the high end of [lo, hi].

    A face seen end-on (an extent under 0.3 m) is taken as whole: its cuts are across the other axis.
    """
    ext = hi - lo
    if ext < 0.3 or len(cut) == 0:
        return False, False
    tol = min(0.3, ext / 3)
    return bool(np.any(np.abs(cut - lo) < tol)), bool(np.any(np.abs(cut - hi) < tol))


def _car(points: np.ndarray, cut_pts: np.ndarray, cam_xy: np.ndarray, p: DetectorParams) -> tuple[Box, ...]:
    """Pose hypotheses of one car from its world points (N, 3) and the points at mask cuts (M, 3)."""
    band = points[(points[:, 2] > p.band_low) & (points[:, 2] < p.band_high)]
    if len(band) < 8:
        band = points
    xy = band[:, :2]
    if len(xy) > p.max_points:
        xy = xy[np.linspace(0, len(xy) - 1, p.max_points).astype(int)]
    origin = xy.mean(axis=0)
    th = _closeness_yaw(xy - origin)
    cabin = points[points[:, 2] > p.cabin_low, :2]
    out = []
    for long_axis in (0, 1):
        yaw = th + long_axis * math.pi / 2
        u = np.array([math.cos(yaw), math.sin(yaw)])
        v = np.array([-u[1], u[0]])
        a, b = (band[:, :2] - origin) @ u, (band[:, :2] - origin) @ v
        ca, cb = (cut_pts[:, :2] - origin) @ u, (cut_pts[:, :2] - origin) @ v
        cam_a, cam_b = (cam_xy - origin) @ u, (cam_xy - origin) @ v
        lo_a, hi_a = np.percentile(a, [0.5, 99.5])
        lo_b, hi_b = np.percentile(b, [0.5, 99.5])
        centre_a = _place(lo_a, hi_a, cam_a, p.car_length, *_cut_ends(ca, lo_a, hi_a))
        centre_b = _place(lo_b, hi_b, cam_b, p.car_width, *_cut_ends(cb, lo_b, hi_b))
        # Dimension fit: visible extents beyond the class size make the axis choice unlikely.
        ext_a, ext_b = hi_a - lo_a, hi_b - lo_b
        misfit = max(0.0, ext_a - p.car_length) + 3.0 * max(0.0, ext_b - p.car_width - 0.15)
        if max(ext_a, ext_b) <= p.car_width + 0.4:
            misfit += 0.3 * (ext_a > ext_b)  # no side seen: most likely an end-on view, the long axis the thin one
        else:
            misfit += 0.5 * (ext_a < ext_b)
        centre = origin + centre_a * u + centre_b * v
        lo_box, hi_box = centre_a - p.car_length / 2, centre_a + p.car_length / 2
        front_cost = _front_cost(cabin, origin, u, lo_box, hi_box, cam_a, ext_a > p.car_width + 0.4, p)
        for direction, dcost in ((1.0, front_cost), (-1.0, -front_cost)):
            fwd = direction * u
            rear = centre - (p.car_length / 2 - p.rear_overhang) * fwd
            yaw_d = math.atan2(fwd[1], fwd[0])
            out.append(Box(float(rear[0]), float(rear[1]), float(centre[0]), float(centre[1]), yaw_d, p.car_length, p.car_width, misfit + 0.5 * (1 + dcost)))
    return tuple(sorted(out, key=lambda bx: bx.score))


def _front_cost(cabin: np.ndarray, origin, u, lo_box: float, hi_box: float, cam_a: float, side_seen: bool,
                p: DetectorParams) -> float:
    """In [-1, 1]: -1 when the cabin says the +u end is the front, +1 when it says the -u end is, 0 unknown.

    With the side and the whole cabin seen both cabin gaps count, else only the near one (the roof's far end
    is barely seen from the roof camera).
    """
    if len(cabin) < 5:
        return 0.0
    s = (cabin - origin) @ u
    c_lo, c_hi = np.percentile(s, [2, 98])
    g_lo, g_hi = c_lo - lo_box, hi_box - c_hi
    if side_seen and c_hi - c_lo > 0.8 * (p.car_length - p.cabin_rear_gap - p.cabin_front_gap):
        fwd_plus = abs(g_lo - p.cabin_rear_gap) + abs(g_hi - p.cabin_front_gap)
        fwd_minus = abs(g_lo - p.cabin_front_gap) + abs(g_hi - p.cabin_rear_gap)
    elif cam_a <= 0.5 * (lo_box + hi_box):  # end-on from the -u side: only the near gap
        fwd_plus, fwd_minus = abs(g_lo - p.cabin_rear_gap), abs(g_lo - p.cabin_front_gap)
    else:
        fwd_plus, fwd_minus = abs(g_hi - p.cabin_front_gap), abs(g_hi - p.cabin_rear_gap)
    return float(np.clip((fwd_plus - fwd_minus) / 0.7, -1.0, 1.0))


def _pedestrian(points: np.ndarray, cam_xy: np.ndarray, p: DetectorParams) -> tuple[Box, ...]:
    c = np.median(points[:, :2], axis=0)
    ray = c - cam_xy
    c = c + p.ped_radius * 0.8 * ray / max(float(np.hypot(*ray)), 1e-6)  # the seen surface -> the body axis
    return (Box(float(c[0]), float(c[1]), float(c[0]), float(c[1]), math.nan, p.ped_size, p.ped_size, 0.0),)


def _smoothed(depth: np.ndarray, mask: np.ndarray, k: int) -> np.ndarray | None:
    """The depth averaged over the mask's pixels in a k x k window (None for k <= 1): noisy depth's spread
    shrinks about k times, a plane's depth is kept (it is linear in the pixel coordinates)."""
    if k <= 1:
        return None
    m = mask.astype(float)
    num = uniform_filter(np.where(mask, depth, 0.0).astype(float), k, mode="constant")
    return num / np.maximum(uniform_filter(m, k, mode="constant"), 1e-9)


def detect(frame: CameraFrame, params: DetectorParams | None = None) -> list[BoxDetection]:
    """Every car and pedestrian in a sensor frame within the range and pixel limits, sorted by instance label.

    Args:
        frame: one `sim.sensors.CameraFrame` (depth and instances).
        params: limits and class geometry.

    Returns:
        One `BoxDetection` per detected object (instance labels are not passed on).
    """
    p = params or DetectorParams()
    inst = frame.instance
    labels, counts = np.unique(inst[inst >= 0], return_counts=True)
    labels = [int(lab) for lab, n in zip(labels, counts) if n >= p.min_pixels]
    if not labels:
        return []
    cam_xy = frame.cam_pos[:2]
    out = []
    for lab in labels:
        rr, cc = np.nonzero(inst == lab)
        r0, c0 = int(rr.min()), int(cc.min())
        mask, cut, truncated, occluded = _cuts(frame, lab, r0, int(rr.max()) + 1, c0, int(cc.max()) + 1)
        rows, cols = np.nonzero(mask)
        cut = cut[rows, cols]
        depth = _smoothed(frame.depth[r0:r0 + mask.shape[0], c0:c0 + mask.shape[1]], mask, p.depth_smooth)
        pts = frame.points_world(rows + r0, cols + c0, None if depth is None else depth[rows, cols])
        ok = np.isfinite(pts).all(axis=1)
        pts, cut = pts[ok], cut[ok]
        if len(pts) < p.min_pixels or np.hypot(*(np.median(pts[:, :2], axis=0) - cam_xy)) > p.max_range:
            continue
        kind = frame.instance_class.get(lab, CAR)
        hyps = _pedestrian(pts, cam_xy, p) if kind == PEDESTRIAN else _car(pts, pts[cut], cam_xy, p)
        out.append(BoxDetection(kind, hyps, len(pts), truncated, occluded))
    return out


__all__ = ["Box", "BoxDetection", "DetectorParams", "detect"]
