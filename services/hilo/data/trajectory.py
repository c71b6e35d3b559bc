"""Planar trajectories and their resampling onto the laser's 28 ms grid.

How a trajectory is resampled (`resample`): short gaps (NaN) are bridged by a cubic spline over the
valid samples, the samples are low-passed with a zero-phase Butterworth filter (`sosfiltfilt`, so
no lag is added to the ground truth) at their native rate, and a cubic spline through the filtered
samples is evaluated on the grid `t0 + k * period`. Velocities are the spline's analytic derivative
(the same curve as the positions, so integrating the velocity gives back the path).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfilt, sosfilt_zi, sosfiltfilt

LASER_PERIOD_S = 0.028  # Hokuyo UBG-04LX-F01 scan time; the paper syncs everything to it
LASER_RATE_HZ = 1.0 / LASER_PERIOD_S


@dataclass
class Trajectory:
    """A planar path: `t` (N,) seconds from 0, `xy` (N, 2) metres, `vxy` (N, 2) m/s (or None)."""

    t: np.ndarray
    xy: np.ndarray
    vxy: np.ndarray | None = None
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    @property
    def speed(self) -> np.ndarray:
        if self.vxy is None:
            raise ValueError("trajectory has no velocities; resample it first")
        return np.hypot(self.vxy[:, 0], self.vxy[:, 1])

    @property
    def path_length_m(self) -> float:
        return float(np.sum(np.hypot(*np.diff(self.xy, axis=0).T)))


def bridge_gaps(t: np.ndarray, x: np.ndarray, max_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Fill NaN rows of `x` (N, D) by a cubic spline over the valid rows where the gap is at most
    `max_gap_s`; return the longest run (t, x) that is then free of NaN."""
    x = np.asarray(x, dtype=float)
    ok = np.all(np.isfinite(x), axis=1)
    if ok.sum() < 4:
        raise ValueError("fewer than 4 valid samples")
    x = x.copy()
    if not ok.all():
        cs = CubicSpline(t[ok], x[ok], axis=0)
        idx = np.flatnonzero(~ok)
        # group missing samples into gaps and bridge only the short interior ones
        splits = np.flatnonzero(np.diff(idx) > 1) + 1
        for g in np.split(idx, splits):
            lo, hi = g[0] - 1, g[-1] + 1
            if lo >= 0 and hi < len(t) and t[hi] - t[lo] <= max_gap_s + 1e-9:
                x[g] = cs(t[g])
    ok = np.all(np.isfinite(x), axis=1)
    # longest run of valid samples
    edges = np.diff(np.concatenate([[0], ok.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    k = int(np.argmax(ends - starts))
    return t[starts[k] : ends[k]], x[starts[k] : ends[k]]


def lowpass(x: np.ndarray, rate_hz: float, cutoff_hz: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass along axis 0 (skipped if the cutoff is near Nyquist)."""
    if cutoff_hz <= 0 or cutoff_hz >= 0.45 * rate_hz:
        return np.asarray(x, dtype=float)
    sos = butter(order, cutoff_hz, btype="low", fs=rate_hz, output="sos")
    padlen = min(3 * (2 * len(sos) + 1), len(x) - 1)
    return sosfiltfilt(sos, x, axis=0, padlen=padlen)


def _bridged(t: np.ndarray, xy: np.ndarray, max_gap_s: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The longest run of samples with short gaps bridged (`bridge_gaps`), and its sample rate."""
    t, xy = bridge_gaps(np.asarray(t, dtype=float), xy, max_gap_s)
    return t, xy, 1.0 / float(np.median(np.diff(t)))


def _grid(t: np.ndarray, period_s: float) -> np.ndarray:
    """The steps t[0] + k * period_s within the samples' span."""
    n = int(np.floor((t[-1] - t[0]) / period_s + 1e-9)) + 1
    return t[0] + period_s * np.arange(n)


def resample(
    t: np.ndarray,
    xy: np.ndarray,
    period_s: float = LASER_PERIOD_S,
    cutoff_hz: float = 6.0,
    max_gap_s: float = 0.1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample uniformly sampled `xy` (N, D) at times `t` onto `t0 + k*period_s`.

    Returns (t_new starting at 0, xy_new, vxy_new). `cutoff_hz` 6 Hz default: the usual cut-off
    for gait marker data (Winter); it keeps the pelvis' step-frequency sway (~1-2 Hz) and removes
    marker jitter. Set `cutoff_hz=0` to skip the filter."""
    t, xy, rate = _bridged(t, xy, max_gap_s)
    cs = CubicSpline(t, lowpass(xy, rate, cutoff_hz), axis=0)
    tn = _grid(t, period_s)
    return tn - t[0], cs(tn), cs(tn, 1)


#: stamps within this of the grid count as on it (the recordings' CSVs write stamps to 0.1 ms)
GRID_TOL_S = 1e-4


def on_grid(t: np.ndarray, period_s: float, tol_s: float = GRID_TOL_S) -> bool:
    """Whether the steps of `t` are all `period_s` (within `tol_s`)."""
    d = np.diff(np.asarray(t, dtype=float))
    return len(d) > 0 and bool(np.all(np.abs(d - period_s) <= tol_s))


def to_grid(traj: Trajectory, period_s: float = LASER_PERIOD_S, cutoff_hz: float = 0.0) -> Trajectory:
    """`traj` on the grid `k * period_s` from t = 0, with velocities. Samples already on it are kept
    as they are (their velocities too; central differences of the positions where it has none);
    others are resampled (`resample`, unfiltered by default: the path as given, spline-derivative
    velocities)."""
    t = np.asarray(traj.t, dtype=float)
    if on_grid(t, period_s) and np.isfinite(traj.xy).all():  # gaps (NaN rows) go through `resample`
        v = traj.vxy if traj.vxy is not None else np.gradient(traj.xy, t, axis=0)
        return Trajectory(t=t - t[0], xy=traj.xy, vxy=v, source=traj.source, meta=dict(traj.meta))
    tn, xy, v = resample(t, traj.xy, period_s=period_s, cutoff_hz=cutoff_hz)
    meta = dict(traj.meta, resampled_period_s=period_s)
    return Trajectory(t=tn, xy=xy, vxy=v, source=traj.source, meta=meta)


def causal_resample(
    t: np.ndarray,
    xy: np.ndarray,
    period_s: float = LASER_PERIOD_S,
    cutoff_hz: float = 0.0,
    max_gap_s: float = 0.1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What an online estimator has of `xy` at each step of `resample`'s grid: the last sample at or
    before each step, the velocity its backward difference to the last sample at least a step before
    it (over their own time apart; 0 at the first). No step reads a sample after it, as `resample`'s
    zero-phase filter and whole-trial spline do (their history windows carry samples of their own
    future). `cutoff_hz` > 0 low-passes the samples first, forwards
    only (started at rest on the first sample): a 4th-order Butterworth at 6 Hz lags ~70 ms, 8 cm at
    1.2 m/s. Returns (t_new starting at 0, xy_new, vxy_new), on the grid of `resample(t, xy, period_s,
    max_gap_s=max_gap_s)` (short gaps are bridged alike, by a spline over the valid samples)."""
    t, xy, rate = _bridged(t, xy, max_gap_s)
    xf = np.asarray(xy, dtype=float)
    if 0 < cutoff_hz < 0.45 * rate:
        sos = butter(4, cutoff_hz, btype="low", fs=rate, output="sos")
        zi = sosfilt_zi(sos)[:, :, None] * xf[0][None, None, :]
        xf, _ = sosfilt(sos, xf, axis=0, zi=zi)
    tn = _grid(t, period_s)
    j = np.clip(np.searchsorted(t, tn + 1e-9, side="right") - 1, 0, len(t) - 1)
    # the velocity over the samples of the last period: from the last sample at least a period back
    back = np.clip(np.searchsorted(t, t[j] - period_s + 1e-9, side="right") - 1, 0, len(t) - 1)
    span = (t[j] - t[back])[:, None]
    v = np.divide(xf[j] - xf[back], span, out=np.zeros_like(xf[j]), where=span > 0)
    return tn - t[0], xf[j], v
