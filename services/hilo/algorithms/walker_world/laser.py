"""A 2D laser like the Hokuyo UBG-04LX-F01, by vectorised ray casting.

Geometry (Hokuyo SCIP 2.0 protocol spec, sensor parameter table for the URG-04LX / UBG-04LX
family): 1024 slit divisions per turn (0.3515625 deg, "0.36 deg"), measurement steps 44..725 with
the front at step 384, i.e. 682 beams from -119.53 to +119.88 deg (239.41 deg between the first
and last beam; the spec table says 239.77 deg, counting one step more); 28 ms per
scan (the paper's 0.028 s/scan). Range: minimum 20 mm; maximum 4.0 m (the guaranteed detection
range of this family; the sensor reports up to 5.6 m, DMAX, on bright targets). Noise: Gaussian
with sd 10 mm up to 1 m and 1 % of the range beyond (the family's stated accuracy, taken as 1 sd).
Beams with no return within range are +inf, random dropouts NaN, as in real scans (the
legtracker recording here holds both).

The scene: leg cross-sections at the laser height (circles) and line-segment walls. The laser
frame: x forward along the laser's boresight (on the rollator, facing back towards the user),
angles counter-clockwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hilo.algorithms.legtracking.scan import UBG04LX_RANGE_M, UBG04LX_SLIT_DIVISION, UBG04LX_STEPS

SLIT_DIVISION = UBG04LX_SLIT_DIVISION
STEP_FIRST, STEP_FRONT, STEP_LAST = UBG04LX_STEPS


@dataclass
class LaserConfig:
    angle_increment: float = 2 * np.pi / SLIT_DIVISION
    angle_min: float = (STEP_FIRST - STEP_FRONT) * 2 * np.pi / SLIT_DIVISION
    n_beams: int = STEP_LAST - STEP_FIRST + 1  # 682
    range_min: float = UBG04LX_RANGE_M[0]
    range_max: float = UBG04LX_RANGE_M[1]
    scan_time_s: float = 0.028
    noise_sd_m: float = 0.01  # up to `noise_rel_from_m`
    noise_rel: float = 0.01  # beyond: sd = noise_rel * range
    noise_rel_from_m: float = 1.0
    dropout_prob: float = 0.002  # spurious no-returns (NaN); real scans show a few per scan
    # mount on the rollator base, facing the user (yaw pi); at the base's reference point, so the
    # separation of the reference rollator (the paper's human-robot distance) is CoM to laser
    mount_x_m: float = 0.0
    mount_y_m: float = 0.0
    mount_yaw: float = float(np.pi)
    frame_id: str = "laser"

    @property
    def angle_max(self) -> float:
        return self.angle_min + (self.n_beams - 1) * self.angle_increment

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.n_beams)

    def geometry(self) -> dict:
        """What a consumer of the scan (the leg tracker) needs to know."""
        return {
            "angle_min": self.angle_min,
            "angle_max": self.angle_max,
            "angle_increment": self.angle_increment,
            "n_beams": self.n_beams,
            "range_min": self.range_min,
            "range_max": self.range_max,
            "scan_time_s": self.scan_time_s,
            "frame_id": self.frame_id,
        }


@dataclass
class Scene:
    """Circles (K, 2) centres with radii (K,), and segments (S, 2, 2) [start/end, xy]."""

    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    radii: np.ndarray = field(default_factory=lambda: np.zeros(0))
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))


def rectangle_room(xmin: float, ymin: float, xmax: float, ymax: float) -> np.ndarray:
    c = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]])
    return np.stack([c, np.roll(c, -1, axis=0)], axis=1)


def cast(origin: np.ndarray, angles: np.ndarray, scene: Scene) -> np.ndarray:
    """Exact distance along each ray (B,) to the nearest circle or segment; inf where none."""
    return cast_dirs(origin, np.stack([np.cos(angles), np.sin(angles)], axis=1), scene)


def cast_dirs(origin: np.ndarray, d: np.ndarray, scene: Scene) -> np.ndarray:
    """`cast` with unit ray directions `d` (B, 2) given."""
    best = np.full(len(d), np.inf)
    if len(scene.radii):
        oc = scene.circles - origin  # K x 2
        b = d @ oc.T  # B x K: projection of the centre on the ray
        c = np.sum(oc * oc, axis=1) - scene.radii**2  # K
        disc = b * b - c
        with np.errstate(invalid="ignore"):
            tt = b - np.sqrt(disc)
        tt = np.where((disc >= 0) & (tt > 0), tt, np.inf)
        best = np.minimum(best, tt.min(axis=1))
    if len(scene.segments):
        p = scene.segments[:, 0] - origin  # S x 2
        e = scene.segments[:, 1] - scene.segments[:, 0]  # S x 2
        # o + t d = p + u e  ->  t = (p x e) / (d x e), u = (p x d) / (d x e)
        den = d[:, 0:1] * e[:, 1] - d[:, 1:2] * e[:, 0]  # B x S
        pxe = p[:, 0] * e[:, 1] - p[:, 1] * e[:, 0]  # S
        pxd = p[:, 0] * d[:, 1:2] - p[:, 1] * d[:, 0:1]  # B x S
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = pxe / den
            u = pxd / den
        ok = (np.abs(den) > 1e-12) & (tt > 0) & (u >= 0) & (u <= 1)
        best = np.minimum(best, np.where(ok, tt, np.inf).min(axis=1))
    return best


class Laser:
    def __init__(self, cfg: LaserConfig | None = None, seed: int = 0):
        self.cfg = cfg or LaserConfig()
        self.rng = np.random.default_rng(seed)
        self._angles = self.cfg.angles
        self._cs = np.stack([np.cos(self._angles), np.sin(self._angles)], axis=1)  # beam dirs, laser frame

    def pose_in_world(self, robot_pose) -> tuple[float, float, float]:
        x, y, th = robot_pose
        c, s = np.cos(th), np.sin(th)
        cfg = self.cfg
        return (
            x + c * cfg.mount_x_m - s * cfg.mount_y_m,
            y + s * cfg.mount_x_m + c * cfg.mount_y_m,
            th + cfg.mount_yaw,
        )

    def scan(self, robot_pose, scene: Scene, noise: bool = True) -> np.ndarray:
        """Ranges (n_beams,) float32 as the laser at `robot_pose` (x, y, theta of the base) sees `scene`."""
        lx, ly, lth = self.pose_in_world(robot_pose)
        c, sn = np.cos(lth), np.sin(lth)
        d = self._cs @ np.array([[c, sn], [-sn, c]])  # rotate the beam directions into the world
        r = cast_dirs(np.array([lx, ly]), d, scene)
        cfg = self.cfg
        if noise:
            sd = np.where(r <= cfg.noise_rel_from_m, cfg.noise_sd_m, cfg.noise_rel * r)
            fin = np.isfinite(r)
            r = np.where(fin, r + self.rng.standard_normal(r.shape) * np.where(fin, sd, 0.0), r)
        r = np.where(r > cfg.range_max, np.inf, r)
        r = np.where(r < cfg.range_min, np.nan, r)
        if noise and cfg.dropout_prob > 0:
            r = np.where(self.rng.random(r.shape) < cfg.dropout_prob, np.nan, r)
        return r.astype(np.float32)
