"""Jump-distance clustering of a scan's points and the per-segment shape features, vectorised.

Consecutive returns (in beam order) belong to one segment while the Euclidean jump between them
stays below a threshold that grows with range and with the number of beams skipped, so a leg with
a missing beam inside it stays whole, and two legs a hand apart split. Features are computed for
all segments at once with `np.add.reduceat` (no per-beam Python loop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SegmentationConfig:
    # Minimum jump that splits two segments: below the gap between two legs in mid-stride (~0.1 m+),
    # above the spacing of returns on one leg even at the scan's far end (5.6 m x 0.35 deg = 3.4 cm).
    jump_min_m: float = 0.10
    # Extra allowance per skipped beam, in units of the beam spacing at that range (a missing beam or
    # two inside a leg must not split it), for at most max_skipped_beams: a longer run of beams
    # without return is what separates two legs.
    jump_beam_factor: float = 1.5
    max_skipped_beams: int = 3
    # Beams without return across more than this (m, at the nearer return's range) split a segment
    # whatever the jump: light passed between (two legs of different people 0.1 m apart, not one leg).
    empty_gap_split_m: float = 0.05
    # Segments with fewer returns carry no shape: a leg at 5.6 m still gives ~3 returns at 0.35 deg.
    min_points: int = 3
    # Segments wider than this are walls, cars, bushes: a person's two legs side by side are < 0.6 m.
    max_width_m: float = 0.8


@dataclass
class Segments:
    """All segments of one scan; arrays of length S, points arrays of length N (valid returns)."""

    points: np.ndarray  # N x 2, the returns of the kept segments, in beam order
    beams: np.ndarray  # N, beam index of each of them
    seg_of_point: np.ndarray  # N, segment index of each return
    start: np.ndarray  # S, first point index
    stop: np.ndarray  # S, one past the last point index
    n: np.ndarray  # S, returns
    centroid: np.ndarray  # S x 2
    mean_range: np.ndarray  # S
    width: np.ndarray  # S, first-to-last return distance
    minor_std: np.ndarray  # S, spread across the principal axis (0 for a line)
    major_std: np.ndarray  # S
    circle_centre: np.ndarray  # S x 2, algebraic circle fit
    circle_radius: np.ndarray  # S
    circle_resid: np.ndarray  # S, RMS distance of the returns from the fitted circle
    convexity: np.ndarray  # S, mean depth of returns in front of the chord, relative to the width
    density: np.ndarray  # S, returns / beams spanned (1 for a solid surface)
    occluded: np.ndarray  # S bool, a neighbouring beam returns closer (the segment may be cut)

    def __len__(self) -> int:
        return int(self.start.size)

    def points_of(self, i: int) -> np.ndarray:
        return self.points[self.start[i] : self.stop[i]]


def _empty() -> Segments:
    z = np.zeros(0)
    z2 = np.zeros((0, 2))
    zi = np.zeros(0, dtype=np.int64)
    return Segments(z2, zi, zi, zi, zi, zi, z2, z, z, z, z, z2, z, z, z, z, np.zeros(0, bool))


def segment_scan(
    beams: np.ndarray,
    ranges: np.ndarray,
    points: np.ndarray,
    angle_increment: float,
    cfg: SegmentationConfig,
    all_ranges: np.ndarray | None = None,
) -> Segments:
    """Cluster the valid returns (beam indices, their ranges and points, in beam order) into segments."""
    n_pts = beams.size
    if n_pts < cfg.min_points:
        return _empty()
    step = np.diff(points, axis=0)
    jump = np.hypot(step[:, 0], step[:, 1])
    skipped = np.diff(beams)  # 1 when adjacent beams
    rmin = np.minimum(ranges[:-1], ranges[1:])
    thr = cfg.jump_min_m + cfg.jump_beam_factor * rmin * angle_increment * np.minimum(
        skipped - 1, cfg.max_skipped_beams
    )
    # Beams without return spanning more than a leg's dropouts: free space lies between the two returns,
    # however close their ends (two people's legs 0.12 m apart across 14 empty beams at 1.3 m were one;
    # counted in beams, 5 dropouts inside one leg at 0.6 m, 2 cm of it, cut the leg in two).
    empty = (skipped - 1) * rmin * angle_increment
    brk = np.flatnonzero((jump > thr) | (empty > cfg.empty_gap_split_m)) + 1
    start = np.concatenate(([0], brk))
    stop = np.concatenate((brk, [n_pts]))
    n = stop - start
    keep = n >= cfg.min_points
    start, stop, n = start[keep], stop[keep], n[keep]
    if start.size == 0:
        return _empty()
    first = points[start]
    last = points[stop - 1]
    width = np.hypot(*(last - first).T)
    keep = width <= cfg.max_width_m
    start, stop, n, first, last, width = (
        start[keep],
        stop[keep],
        n[keep],
        first[keep],
        last[keep],
        width[keep],
    )
    if start.size == 0:
        return _empty()

    # Points of kept segments only, contiguous, so reduceat sums exactly each segment.
    sid = np.repeat(np.arange(start.size), n)
    sel = np.repeat(start, n) + (np.arange(sid.size) - np.repeat(np.cumsum(n) - n, n))
    p = points[sel]
    rs = ranges[sel]
    cs = np.cumsum(n) - n  # segment starts in the compacted arrays
    nf = n.astype(np.float64)

    centroid = np.add.reduceat(p, cs, axis=0) / nf[:, None]
    mean_range = np.add.reduceat(rs, cs) / nf
    q = p - np.repeat(centroid, n, axis=0)  # centred coordinates keep the fits well conditioned
    qx, qy = q[:, 0], q[:, 1]
    qq = qx * qx + qy * qy
    mom = np.add.reduceat(
        np.stack([qx * qx, qx * qy, qy * qy, qx * qq, qy * qq, qq], axis=1), cs, axis=0
    )  # S x 6
    sxx, sxy, syy, sxq, syq, sq = mom.T
    # Principal axes from the covariance.
    cxx, cxy, cyy = sxx / nf, sxy / nf, syy / nf
    tr = cxx + cyy
    disc = np.sqrt(np.maximum(((cxx - cyy) * 0.5) ** 2 + cxy**2, 0.0))
    major_std = np.sqrt(np.maximum(tr * 0.5 + disc, 0.0))
    minor_std = np.sqrt(np.maximum(tr * 0.5 - disc, 0.0))
    # Algebraic (Kasa) circle fit in centred coordinates: x^2+y^2 + D x + E y + F = 0, with sum x = sum y = 0.
    a = np.zeros((start.size, 3, 3))
    a[:, 0, 0], a[:, 0, 1], a[:, 1, 0], a[:, 1, 1], a[:, 2, 2] = sxx, sxy, sxy, syy, nf
    b = -np.stack([sxq, syq, sq], axis=1)
    det = sxx * syy - sxy * sxy
    ok = det > 1e-14
    a[~ok] = np.eye(3)
    sol = np.linalg.solve(a, b[..., None])[..., 0]
    dd, ee, ff = sol.T
    radius = np.sqrt(np.maximum((dd * dd + ee * ee) * 0.25 - ff, 0.0))
    cc = np.stack([-dd * 0.5, -ee * 0.5], axis=1)
    radius[~ok] = 10.0  # a line: a very large circle
    cc[~ok] = 0.0
    circle_centre = centroid + cc
    dq = q - np.repeat(cc, n, axis=0)
    resid_pt = np.hypot(dq[:, 0], dq[:, 1]) - np.repeat(radius, n)
    circle_resid = np.sqrt(np.add.reduceat(resid_pt * resid_pt, cs) / nf)
    # Depth of each return in front of the chord (toward the sensor), relative to the width.
    chord = last - first
    normal = np.stack([-chord[:, 1], chord[:, 0]], axis=1) / np.maximum(width, 1e-9)[:, None]
    flip = np.sign(-(normal * first).sum(axis=1))  # make the normal point to the sensor
    normal *= np.where(flip == 0, 1.0, flip)[:, None]
    depth = ((p - np.repeat(first, n, axis=0)) * np.repeat(normal, n, axis=0)).sum(axis=1)
    convexity = np.add.reduceat(depth, cs) / nf / np.maximum(width, 1e-3)
    b0 = beams[start]
    b1 = beams[stop - 1]
    density = nf / (b1 - b0 + 1)
    occluded = np.zeros(start.size, dtype=bool)
    if all_ranges is not None:
        nb = all_ranges.shape[0]
        with np.errstate(invalid="ignore"):
            lo = np.clip(b0 - 1, 0, nb - 1)
            hi = np.clip(b1 + 1, 0, nb - 1)
            occluded = ((all_ranges[lo] < ranges[start] - 0.05) & (b0 > 0)) | (
                (all_ranges[hi] < ranges[stop - 1] - 0.05) & (b1 < nb - 1)
            )
    return Segments(
        points=p,
        beams=beams[sel],
        seg_of_point=sid,
        start=cs,
        stop=cs + n,
        n=n,
        centroid=centroid,
        mean_range=mean_range,
        width=width,
        minor_std=minor_std,
        major_std=major_std,
        circle_centre=circle_centre,
        circle_radius=radius,
        circle_resid=circle_resid,
        convexity=convexity,
        density=density,
        occluded=occluded,
    )
