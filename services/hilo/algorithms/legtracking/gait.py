"""Gait analysis from the two tracked legs: walking orientation, heel strikes, step and stride length,
gait phase.

The signal is s(t) = (leg_A - leg_B) . h, the legs' separation along the walking direction h. It
oscillates once per stride; its maximum is leg A's heel strike (A furthest in front), its minimum leg
B's. Step length is |s| at the strike, stride length the sum of the last two (opposite) steps, which
is what motion capture measures as the distance between successive strikes of one foot when walking
straight. All of it is relative between the legs, so it holds in a moving sensor frame, with or
without odometry.

With odometry (world velocities, and the points stored at past strikes carried into each new sensor
frame by `transform`) step and stride are instead the distance the CoM travelled between successive
strikes (one step) and between successive strikes of one leg (one stride): over a gait cycle every
point of the walking body moves one stride, so this does not depend on the laser's height or the
user's leg length, which scale the separation at shin height (by 0.6-0.7 on the mocap trials).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass
class GaitConfig:
    # Walking direction in the laser frame before any evidence: 0 = walking away from the laser (a
    # robot following behind, the real recording), pi = toward it (the rollator's laser faces the user).
    heading_prior_rad: float = 0.0
    # Speeds above this (m/s, of the CoM in the filter's frame) give the sign of the walking direction.
    min_speed_mps: float = 0.15
    # Window of inter-leg vectors whose principal axis is the walking axis: about two strides.
    axis_window_s: float = 2.0
    # The axis is trusted once the along-axis spread is this many times the across-axis spread.
    axis_min_ratio: float = 2.0
    # A strike needs this much separation (m): below it the legs are side by side (standing).
    min_step_m: float = 0.08
    # A strike is the extremum of the separation within +-this (s): at 35.7 Hz the 3-scan extremum
    # of a separation measured to ~1 cm finds noise; 0.1 s is +-1 scan at 10 Hz, +-3 at 35.7 Hz.
    peak_half_window_s: float = 0.1
    # Two strikes of opposite legs are at least this far apart in time (cadence < 3 steps/s).
    min_step_interval_s: float = 0.25
    # Separation measured at the laser's height scaled to the feet: a leg pivots at the hip, so feet
    # separate by hip_height / (hip_height - laser_height) times more. None = no correction.
    laser_height_m: float | None = None
    hip_height_m: float = 0.9
    # With odometry, step and stride from the CoM's travel between strikes (see the module doc).
    travel_lengths: bool = True
    # Whose travel: "com" (the filtered CoM at the strike's time) or "leg" (the striking leg at
    # detection, in stance). With the 3-point peak, tuning split, own-marker trials: com 2.9 / leg
    # 2.6 cm; gait-model: com 2.7 / leg 3.2 cm; a regular synthetic gait: leg up to 4 cm off (it is
    # measured peak_half_window_s after its strike, the shank already rotating); with the fitted
    # vertex, com: 2.4 cm own-marker tuning, < 1 cm synthetic.
    travel_point: str = "com"
    # Successive strikes further apart than this are no step (a strike was missed between): 1.2 s is
    # 50 steps/min, slower than the slowest frail gait (~70).
    max_step_s: float = 1.2
    # A stride's two steps may differ in duration up to this ratio (hemiparetic gait reaches ~1.3-1.5);
    # beyond it a strike was missed and the "stride" spans more than one.
    max_step_time_ratio: float = 1.6
    # The legs keep their sides (step width 0.1-0.2 m): A found this far (m) on B's side, against
    # the running lateral offset, means the tracks swapped legs. None: trust the tracks.
    swap_lateral_m: float | None = 0.05
    # A leg faster than this relative to the CoM, along the walking direction, is swinging (m/s).
    swing_speed_mps: float = 0.25
    # Slower than this (m/s) with the legs together is standing.
    standing_speed_mps: float = 0.1


@dataclass
class GaitEvent:
    stamp_s: float
    leg: str  # "left" or "right"
    step_length_m: float


@dataclass
class GaitState:
    heading_rad: float
    phase_rad: float  # 0 at the left heel strike, pi at the right one; NaN before two strikes
    phase: str  # "unknown", "standing", "left_swing", "right_swing", "double_support"
    step_length_m: float
    stride_length_m: float  # the stride this strike completed (NaN when its checks failed)
    cadence_steps_per_s: float
    events: list[GaitEvent]  # strikes detected in this update
    left_is_a: bool
    # What a consumer of the stride uses between strikes: the last complete stride, held; before the
    # first, twice the last step (a step needs two strikes, a stride three); NaN before any step.
    stride_estimate_m: float = math.nan


class GaitAnalyzer:
    def __init__(self, cfg: GaitConfig | None = None):
        self.cfg = cfg or GaitConfig()
        self.reset()

    @property
    def step_scale(self) -> float:
        c = self.cfg
        if c.laser_height_m is None:
            return 1.0
        return c.hip_height_m / max(c.hip_height_m - c.laser_height_m, 0.1)

    def reset(self) -> None:
        self.heading = self.cfg.heading_prior_rad
        self.diffs: deque[tuple[float, float, float]] = deque()
        self.hist: deque[tuple[float, float]] = deque(maxlen=256)  # (t, s), pruned to the peak window
        self.travel = False  # the last strike's lengths came from the CoM's travel
        self.expect: int = 0  # 0 either, +1 next strike is A's (a maximum), -1 B's
        self.last_event_t: float | None = None
        self.event_times: deque[float] = deque(maxlen=5)
        self.steps: deque[tuple[int, float]] = deque(maxlen=2)
        self.lateral_a = 0.0  # running lateral offset of A relative to B (left of the heading > 0)
        self.swapped = False  # the caller's leg tracks exchanged identities: A here is its leg_b
        self.last_strike: tuple[int, float] | None = None
        # (sign, CoM, time) at the last strikes, the CoM in the current sensor frame.
        self.strike_pos: deque[tuple[int, np.ndarray, float]] = deque(maxlen=3)
        self.last_stride = math.nan  # the last complete stride
        self.last_step = math.nan  # the last measured step

    def rotate(self, dtheta: float) -> None:
        """The sensor turned by dtheta: re-express the heading and the stored vectors."""
        self.heading -= dtheta
        c, s = math.cos(-dtheta), math.sin(-dtheta)
        self.diffs = deque((t, c * x - s * y, s * x + c * y) for t, x, y in self.diffs)

    def transform(self, rot: np.ndarray, trans: np.ndarray, dtheta: float) -> None:
        """The sensor moved (p_new = rot @ (p_old - trans), turned by dtheta): re-express the heading,
        the stored vectors and the stored strike points."""
        self.rotate(dtheta)
        self.strike_pos = deque(((g, rot @ (p - trans), ts) for g, p, ts in self.strike_pos), maxlen=3)

    def update(
        self,
        t: float,
        leg_a: np.ndarray,
        leg_b: np.ndarray,
        com_vel: np.ndarray,
        vel_a: np.ndarray,
        vel_b: np.ndarray,
        vel_is_world: bool = False,
        vel_std: float = 0.0,
        com_pos: np.ndarray | None = None,
    ) -> GaitState:
        """One scan's legs (positions, velocities) and CoM velocity; vel_is_world when odometry made the
        velocities world velocities (else they are relative to a possibly moving sensor); com_pos the
        CoM (for step and stride from its travel, with odometry)."""
        c = self.cfg
        if self.swapped:  # this analyzer's A is the tracker's leg B
            leg_a, leg_b, vel_a, vel_b = leg_b, leg_a, vel_b, vel_a
        d = leg_a - leg_b
        self.diffs.append((t, float(d[0]), float(d[1])))
        while self.diffs and self.diffs[0][0] < t - c.axis_window_s:
            self.diffs.popleft()
        self._update_heading(com_vel, vel_is_world, vel_std)
        h = np.array([math.cos(self.heading), math.sin(self.heading)])
        lat = np.array([-h[1], h[0]])
        lat_now = float(d @ lat)
        if (
            c.swap_lateral_m is not None
            and abs(self.lateral_a) > 0.5 * c.swap_lateral_m
            and lat_now * self.lateral_a < 0
            and abs(lat_now) > c.swap_lateral_m
        ):
            # The legs swapped sides: the tracker's leg tracks exchanged identities (two legs passing
            # in one merged or occluded segment). Keep following the legs, not the tracks.
            self.swapped = not self.swapped
            leg_a, leg_b, vel_a, vel_b = leg_b, leg_a, vel_b, vel_a
            d = -d
            lat_now = -lat_now
            self.diffs[-1] = (t, float(d[0]), float(d[1]))
        self.lateral_a = 0.9 * self.lateral_a + 0.1 * lat_now
        left_is_a = self.lateral_a >= 0
        s = float(d @ h)
        self.hist.append((t, s))
        events: list[GaitEvent] = []
        cand = self._peak_candidate()
        if cand is not None:
            i, sign = cand
            tp, peak = self._vertex(i, sign)
            is_a = sign == 1
            leg = "left" if is_a == left_is_a else "right"
            step_len = peak * self.step_scale
            travel = c.travel_lengths and vel_is_world and com_pos is not None
            if travel:
                if c.travel_point == "leg":
                    # The striking leg now: in stance, it moves far slower than the CoM, so the
                    # strike's timing (the separation is flat in double support) matters less.
                    p = np.asarray(leg_a if is_a else leg_b, float).copy()
                else:
                    # The CoM at the strike's time, from this scan's by its velocity.
                    p = np.asarray(com_pos, float) + (tp - t) * np.asarray(com_vel, float)
                self.strike_pos.append((sign, p, tp))
                if len(self.strike_pos) >= 2 and self._is_step(self.strike_pos[-2], self.strike_pos[-1]):
                    dp = p - self.strike_pos[-2][1]
                    step_len = abs(float(dp @ h)) if c.travel_point == "leg" else float(np.hypot(*dp))
                else:
                    step_len = math.nan  # no travel yet: no step length rather than a mixed one
            else:
                self.strike_pos.clear()
            ev = GaitEvent(stamp_s=tp, leg=leg, step_length_m=step_len)
            events.append(ev)
            self.expect = -sign
            self.last_event_t = tp
            self.event_times.append(tp)
            self.steps.append((sign, ev.step_length_m))
            self.last_strike = (sign, tp)
            self.travel = travel
        # Re-arm when the legs stand together for a while (standing resets the alternation).
        if abs(s) < 0.5 * c.min_step_m and self.last_event_t is not None and t - self.last_event_t > 2.0:
            self.expect = 0
        step = self.steps[-1][1] if self.steps else math.nan
        stride = (
            self.steps[0][1] + self.steps[1][1]
            if len(self.steps) == 2 and self.steps[0][0] != self.steps[1][0]
            else math.nan
        )
        if self.travel:
            sp = self.strike_pos
            ok = len(sp) == 3 and self._is_step(sp[0], sp[1]) and self._is_step(sp[1], sp[2])
            if ok:
                d0, d1 = sp[1][2] - sp[0][2], sp[2][2] - sp[1][2]
                ok = max(d0, d1) <= c.max_step_time_ratio * min(d0, d1)
            stride = float(np.hypot(*(sp[2][1] - sp[0][1]))) if ok else math.nan
        if math.isfinite(stride):
            self.last_stride = stride
        if math.isfinite(step):
            self.last_step = step
        stride_estimate = self.last_stride if math.isfinite(self.last_stride) else 2.0 * self.last_step
        cadence = math.nan
        if len(self.event_times) >= 2:
            dts = np.diff(np.asarray(self.event_times))
            cadence = 1.0 / float(np.mean(dts)) if dts.size and np.mean(dts) > 0 else math.nan
        phase_rad = math.nan
        if self.last_strike is not None and math.isfinite(cadence):
            sign, ts = self.last_strike
            base = 0.0 if (sign == 1) == left_is_a else math.pi  # 0 at the left strike
            phase_rad = (base + math.pi * min((t - ts) * cadence, 1.0)) % (2 * math.pi)
        phase = self._phase(h, com_vel, vel_a, vel_b, s, left_is_a)
        return GaitState(
            heading_rad=self.heading,
            phase_rad=phase_rad,
            phase=phase,
            step_length_m=step,
            stride_length_m=stride,
            cadence_steps_per_s=cadence,
            events=events,
            left_is_a=left_is_a != self.swapped,  # in the caller's terms: is its leg_a the left
            stride_estimate_m=stride_estimate,
        )

    def _vertex(self, i: int, sign: int) -> tuple[float, float]:
        """(time, value) of the extremum at hist[i]: the vertex of a least-squares parabola through
        the samples within +-peak_half_window_s (3 at 10 Hz: the 3-point parabola). In double support
        the separation is flat for ~0.1 s and its noisy maximum wanders; the fitted vertex does not."""
        hw = self.cfg.peak_half_window_s
        tt = np.array([x[0] for x in self.hist])
        a = sign * np.array([x[1] for x in self.hist])
        t1 = tt[i]
        m = np.abs(tt - t1) <= hw + 1e-9
        tau = tt[m] - t1
        if m.sum() >= 3:
            c2, c1, c0 = np.polyfit(tau, a[m], 2)
            if c2 < -1e-9:
                off = -c1 / (2 * c2)
                lo, hi = float(tau.min()), float(tau.max())
                off = min(max(off, 0.5 * lo), 0.5 * hi)  # within half the window
                return t1 + off, float(c0 + c1 * off + c2 * off * off)
        return float(t1), float(a[i])

    def _is_step(self, a: tuple, b: tuple) -> bool:
        """Two stored strikes (sign, CoM, time) are one step: opposite legs, within max_step_s."""
        return a[0] != b[0] and 0 < b[2] - a[2] <= self.cfg.max_step_s

    def _peak_candidate(self) -> tuple[int, int] | None:
        """(index in hist, sign) of a strike: the newest sample at least peak_half_window_s old that is
        the strict extremum of s (sign +1 maximum, -1 minimum) within +-peak_half_window_s, beyond
        min_step_m, of the expected sign, not too soon after the last strike."""
        c = self.cfg
        hw = c.peak_half_window_s
        t_now = self.hist[-1][0]
        while len(self.hist) > 3 and self.hist[1][0] < t_now - 2 * hw - 1e-9:
            self.hist.popleft()
        tt = np.array([x[0] for x in self.hist])
        ss = np.array([x[1] for x in self.hist])
        # The candidate: the last sample with a full half window after it (and one before it).
        late = np.flatnonzero(tt <= t_now - hw + 1e-9)
        if late.size == 0:
            return None
        i = int(late[-1])
        if i == 0 or i == len(tt) - 1 or tt[i] - tt[0] < hw - 1e-9:
            return None
        for sign in (1, -1):  # +1: maximum (A strikes), -1: minimum (B strikes)
            a = sign * ss
            if not (a[i] > c.min_step_m and a[i] >= a[:i].max() and a[i] > a[i + 1 :].max()):
                continue
            if self.expect not in (0, sign):
                continue
            if self.last_event_t is not None and tt[i] - self.last_event_t < c.min_step_interval_s:
                continue
            return i, sign
        return None

    def _update_heading(self, com_vel: np.ndarray, vel_is_world: bool, vel_std: float) -> None:
        c = self.cfg
        # Only a world velocity tells which way the person walks, and only once the filter is sure of
        # it; a velocity relative to a robot that follows is mostly noise, so then the sign comes from
        # continuity with the last heading.
        speed = float(np.hypot(*com_vel)) if vel_is_world else 0.0
        if speed < 3.0 * vel_std:
            speed = 0.0
        ref = self.heading
        if speed > c.min_speed_mps:
            ref = math.atan2(com_vel[1], com_vel[0])
        if len(self.diffs) >= 5:
            arr = np.asarray(self.diffs)[:, 1:]
            arr = arr - arr.mean(axis=0)  # A-B has a constant lateral part (the step width): remove it
            cov = arr.T @ arr / arr.shape[0]
            w, v = np.linalg.eigh(cov)
            if w[1] > c.axis_min_ratio**2 * max(w[0], 1e-6):
                ax = v[:, 1]
                ang = math.atan2(ax[1], ax[0])
                # Sign: the axis direction nearest the reference (velocity, else the last heading).
                if math.cos(ang - ref) < 0:
                    ang += math.pi
                self.heading = _wrap(ang)
                return
        if speed > c.min_speed_mps:
            self.heading = _wrap(ref)

    def _phase(self, h, com_vel, vel_a, vel_b, s, left_is_a) -> str:
        c = self.cfg
        if float(np.hypot(*com_vel)) < c.standing_speed_mps and abs(s) < c.min_step_m and self.expect == 0:
            return "standing"
        ra = float((vel_a - com_vel) @ h)
        rb = float((vel_b - com_vel) @ h)
        if max(ra, rb) < c.swing_speed_mps:
            return "double_support"
        a_swings = ra > rb
        return "left_swing" if a_swings == left_is_a else "right_swing"


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
