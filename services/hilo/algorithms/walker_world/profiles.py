"""Gait profiles for the paper's mobility classes, each a stated transformation of a real CoM path.

- normal: the path as recorded.
- slow: time stretched by 1 / `speed_scale` (same path, slower), strides shortened by
  `step_length_scale` on top of what the slower speed gives through L(v).
- ataxic: slower (`speed_scale`); a slow random lateral wander (white noise low-passed at
  1 / (2 pi `wander_tau_s`), stationary sd `wander_sd_m`, zero mean over the walk: `lateral_wander`)
  added across the walking direction gives the sway-free walk, which the legs follow: wider steps
  (`step_width_scale`), irregular strides (per-stride cadence CV `stride_time_cv`, per-step foothold
  noise `step_length_sd_m`, `step_width_sd_m`), feet placed along the sway-free walk's direction. On
  top, across that direction, the CoM sways `sway_amp_m` * sin(2 pi phi_L), phi_L the left leg's own
  stride phase (`gait.own_leg_phase`, irregular strides included): locked to the steps, over the foot
  in stance (left while the left is in stance after its strike, right for the other half stride),
  crossing the walk's line at each heel strike. The legs get that phase and walk velocity through the
  `GaitVariation` (`stride_phase_t`, `walk_v_t`).
- freezing: sudden stops and restarts: at Poisson times (`freeze_rate_per_s`; 0: no freezes) the
  progress along the path ramps to zero within `ramp_s`, stays for U(`freeze_min_s`, `freeze_max_s`),
  and ramps back; strides just before a freeze shortened (festination): over the `festination_s`
  before the ramp down the step length falls linearly to `festination_step_scale` of the profile's,
  stays there through the freeze and recovers over the ramp back (at the same speed, shorter steps
  are quicker ones).

Each maps a `Trajectory` (t, xy, vxy on the 28 ms grid) to a new one plus a `GaitVariation`.
Velocities of the result are central differences of its positions (`np.gradient`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfreqz

from hilo.algorithms.walker_world.gait import GaitParams, GaitVariation, own_leg_phase, stride_phase
from hilo.algorithms.walker_world.geometry import heading_from_velocity
from hilo.data.trajectory import Trajectory, lowpass

PROFILES = ("normal", "slow", "ataxic", "freezing")


@dataclass
class SlowConfig:
    speed_scale: float = 0.55  # frail elderly walk ~0.6-0.8 m/s against ~1.3 m/s of the trials
    step_length_scale: float = 0.8  # shuffling: shorter than L(v) alone at that speed


@dataclass
class AtaxicConfig:
    speed_scale: float = 0.75  # ataxic gait is slower than normal
    sway_amp_m: float = 0.06  # lateral CoM sway, locked to the strides (normal ~2-3 cm)
    wander_sd_m: float = 0.08  # slow drift off the intended line
    wander_tau_s: float = 1.5
    step_width_scale: float = 1.6  # broad-based gait
    stride_time_cv: float = 0.12  # healthy ~0.02-0.03; cerebellar ataxia several times that
    step_length_sd_m: float = 0.06
    step_width_sd_m: float = 0.04


@dataclass
class FreezingConfig:
    speed_scale: float = 0.7  # Parkinsonian gait: slower between freezes
    step_length_scale: float = 0.75  # short steps
    freeze_rate_per_s: float = 0.12  # about one freeze every 8 s of walking
    freeze_min_s: float = 1.0
    freeze_max_s: float = 3.0
    ramp_s: float = 0.4  # sudden: stop / restart within a few steps' fraction
    first_after_s: float = 2.0  # walk at least this long before the first freeze
    #: festination: strides shorten over this long before each freeze (0: not at all) ...
    festination_s: float = 2.0
    #: ... down to this fraction of the profile's step length when the ramp down begins
    festination_step_scale: float = 0.6


@dataclass
class ProfileConfig:
    name: str = "normal"
    slow: SlowConfig = field(default_factory=SlowConfig)
    ataxic: AtaxicConfig = field(default_factory=AtaxicConfig)
    freezing: FreezingConfig = field(default_factory=FreezingConfig)
    seed: int = 0


def _from_zero(traj: Trajectory) -> Trajectory:
    """`traj` with its clock shifted to start at 0."""
    if traj.t[0] == 0:
        return traj
    return Trajectory(
        t=traj.t - traj.t[0], xy=traj.xy, vxy=traj.vxy, source=traj.source, meta=dict(traj.meta)
    )


def _time_warp(traj: Trajectory, rate: np.ndarray, dt: float) -> Trajectory:
    """Play `traj` at progress rate `rate` (samples of d tau / dt on the new grid, 0..), from its
    first sample whatever its clock reads there."""
    traj = _from_zero(traj)  # tau runs from 0: on a clock from 10 s it played 10 s of extrapolation
    tau = np.concatenate([[0.0], np.cumsum(rate[:-1] * dt)])
    keep = tau <= traj.t[-1] + 1e-9
    tau = tau[keep]
    cs = CubicSpline(traj.t, traj.xy, axis=0)
    xy = cs(tau)
    t = dt * np.arange(len(tau))
    v = np.gradient(xy, dt, axis=0)
    meta = dict(traj.meta, time_warp=True)
    return Trajectory(t=t, xy=xy, vxy=v, source=traj.source, meta=meta)


def _rate_until_done(traj: Trajectory, rate_fn, dt: float) -> np.ndarray:
    """Rates on a grid long enough to cover the whole original path."""
    n = int(np.ceil(traj.t[-1] / dt)) + 2
    while True:
        r = rate_fn(n)
        if np.sum(r[:-1]) * dt >= traj.t[-1] or n > 100 * len(traj.t):
            return r
        n *= 2


def freeze_rate(n: int, dt: float, cfg: FreezingConfig, rng: np.random.Generator) -> tuple[np.ndarray, list]:
    """Progress-rate multiplier in [0, 1] with freezes; also the (start, end) of each standstill."""
    r = np.ones(n)
    t = dt * np.arange(n)
    events = []
    if cfg.freeze_rate_per_s <= 0:  # no freezes: the slower, shorter-stepped gait alone
        return r, events
    s = cfg.first_after_s + rng.exponential(1 / cfg.freeze_rate_per_s)
    while s < t[-1]:
        dur = rng.uniform(cfg.freeze_min_s, cfg.freeze_max_s)
        a0, a1 = s, s + cfg.ramp_s  # ramp down
        b0, b1 = a1 + dur, a1 + dur + cfg.ramp_s  # ramp up
        down = np.clip((t - a0) / cfg.ramp_s, 0, 1)
        up = np.clip((t - b0) / cfg.ramp_s, 0, 1)
        shape = 1 - 0.5 * (1 - np.cos(np.pi * down)) + 0.5 * (1 - np.cos(np.pi * up))
        shape = np.where(t < a0, 1.0, np.where(t > b1, 1.0, shape))
        r = np.minimum(r, shape)
        events.append((a1, b0))
        s = b1 + cfg.first_after_s + rng.exponential(1 / cfg.freeze_rate_per_s)
    return r, events


def festination_scale(t: np.ndarray, freezes: list, cfg: FreezingConfig) -> np.ndarray:
    """Per sample of `t`: the factor on the step length before and through each freeze (a standstill
    from a1 to b0 of `freeze_rate`): 1 until `festination_s` before the ramp down (a1 - ramp_s), falling
    linearly to `festination_step_scale` there, held through the freeze, back to 1 over the ramp up."""
    out = np.ones(len(t))
    if cfg.festination_s <= 0 or cfg.festination_step_scale == 1.0:
        return out
    lo = cfg.festination_step_scale
    for a1, b0 in freezes:
        a0 = a1 - cfg.ramp_s
        down = np.clip((t - (a0 - cfg.festination_s)) / cfg.festination_s, 0.0, 1.0)
        up = np.clip((t - b0) / max(cfg.ramp_s, 1e-9), 0.0, 1.0)
        w = np.where(t <= b0, down, 1.0 - up)
        out = np.minimum(out, 1.0 - (1.0 - lo) * w)
    return out


#: the noise behind the wander is drawn this many filter time constants beyond each end of the walk
#: and cropped, so that the low-pass has settled where the walk starts (its edge transient, started
#: from one raw noise sample, is 20 times the stationary sd at the edge and gone within ~8 tau)
WANDER_MARGIN_TAU = 8.0
WANDER_FILTER_ORDER = 2


def _lowpassed_noise_sd(rate_hz: float, cutoff_hz: float, order: int) -> float:
    """The stationary sd of unit white noise through `lowpass` (zero-phase: |H|^2 twice)."""
    if cutoff_hz <= 0 or cutoff_hz >= 0.45 * rate_hz:  # `lowpass` leaves it unfiltered
        return 1.0
    sos = butter(order, cutoff_hz, btype="low", fs=rate_hz, output="sos")
    _, h = sosfreqz(sos, worN=1 << 16)
    return float(np.sqrt(np.mean(np.abs(h) ** 4)))


def lateral_wander(n: int, dt: float, tau_s: float, sd_m: float, rng: np.random.Generator) -> np.ndarray:
    """A slow random drift off the walked line (n,): white noise low-passed (zero-phase Butterworth) at
    1 / (2 pi `tau_s`), drawn with a margin of `WANDER_MARGIN_TAU` time constants each side and
    cropped, its mean over the walk removed, scaled by the filtered noise's stationary sd to `sd_m`.
    (Scaled by the sample sd of a draw as long as the walk, a walk started on the filter's transient,
    0.72 m off at p95 in its first 0.5 s for 0.08 m configured, and a short one was blown up: 48 m on
    12 samples.) A walk much shorter than `tau_s` hardly wanders: the drift has no time to build."""
    if n < 2:
        return np.zeros(n)
    rate, cutoff = 1.0 / dt, 1.0 / (2 * np.pi * tau_s)
    m = int(np.ceil(WANDER_MARGIN_TAU * tau_s / dt))
    raw = lowpass(rng.standard_normal(n + 2 * m), rate, cutoff, order=WANDER_FILTER_ORDER)[m : m + n]
    return sd_m * (raw - raw.mean()) / _lowpassed_noise_sd(rate, cutoff, WANDER_FILTER_ORDER)


def apply_profile(
    traj: Trajectory, cfg: ProfileConfig, params: GaitParams | None = None
) -> tuple[Trajectory, GaitVariation]:
    """The profile's transformation of `traj` and the gait variation its legs get."""
    params = params or GaitParams()
    rng = np.random.default_rng(cfg.seed)
    dt = float(np.median(np.diff(traj.t)))
    if cfg.name == "normal":
        return traj, GaitVariation()
    traj = _from_zero(traj)  # the lengths below are its duration, t[-1]
    if cfg.name == "slow":
        c = cfg.slow
        out = _time_warp(traj, np.full(int(np.ceil(traj.t[-1] / dt / c.speed_scale)) + 2, c.speed_scale), dt)
        out.meta["profile"] = "slow"
        return out, GaitVariation(step_length_scale=c.step_length_scale)
    if cfg.name == "ataxic":
        c = cfg.ataxic
        out = _time_warp(traj, np.full(int(np.ceil(traj.t[-1] / dt / c.speed_scale)) + 2, c.speed_scale), dt)
        th = heading_from_velocity(out.vxy, min_speed=0.05)
        nrm = np.stack([-np.sin(th), np.cos(th)], axis=1)
        wander = lateral_wander(len(out.t), dt, c.wander_tau_s, c.wander_sd_m, rng)
        # the sway-free walk: the slower path and its slow wander, which the legs follow
        walk_xy = out.xy + nrm * wander[:, None]
        walk_v = np.gradient(walk_xy, dt, axis=0)
        var = GaitVariation(
            step_width_scale=c.step_width_scale,
            stride_time_cv=c.stride_time_cv,
            step_length_sd_m=c.step_length_sd_m,
            step_width_sd_m=c.step_width_sd_m,
            walk_v_t=walk_v,
            walk_xy_t=walk_xy,
        )
        # the legs' own stride phase (its irregular strides included), drawn here so that the sway
        # is locked to it: the CoM over the left foot while the left is in stance (its phase in
        # (0, 0.5) after its strike), over the right for the other half, on the line at each strike
        phase0 = stride_phase(out.t, np.hypot(*walk_v.T), params, var, rng)
        var.stride_phase_t = phase0
        th_w = heading_from_velocity(walk_v, min_speed=0.05)
        nrm_w = np.stack([-np.sin(th_w), np.cos(th_w)], axis=1)
        sway = c.sway_amp_m * np.sin(2 * np.pi * own_leg_phase(phase0, 0))
        xy = walk_xy + nrm_w * sway[:, None]
        out = Trajectory(
            t=out.t,
            xy=xy,
            vxy=np.gradient(xy, dt, axis=0),
            source=traj.source,
            meta=dict(out.meta, profile="ataxic"),
        )
        return out, var
    if cfg.name == "freezing":
        c = cfg.freezing
        holder = {}

        def rate_fn(n):
            r, ev = freeze_rate(n, dt, c, np.random.default_rng(cfg.seed))
            holder["events"] = ev
            return c.speed_scale * r

        r = _rate_until_done(traj, rate_fn, dt)
        out = _time_warp(traj, r, dt)
        out.meta["profile"] = "freezing"
        out.meta["freezes_s"] = [(a, b) for a, b in holder["events"] if a < out.t[-1]]
        # festination: every freeze of the draw, also one that starts just past the walk's end
        fest = festination_scale(out.t, holder["events"], c)
        return out, GaitVariation(step_length_scale=c.step_length_scale, step_length_scale_t=fest)
    raise ValueError(f"unknown profile {cfg.name!r}; one of {PROFILES}")


def start_from_standstill(traj: Trajectory, ramp_s: float) -> Trajectory:
    """The same path, but the walk starts from standing and reaches the recorded pace over ramp_s
    (a smoothstep in the playback rate): recorded tracks begin mid-stride at full speed, which no
    user does from a standstill beside a rollator."""
    if ramp_s <= 0:
        return traj
    dt = float(np.median(np.diff(traj.t)))
    n = int(np.ceil((traj.t[-1] - traj.t[0] + ramp_s) / dt)) + 2
    u = np.clip(dt * np.arange(n) / ramp_s, 0.0, 1.0)
    rate = u * u * (3.0 - 2.0 * u)
    shifted = Trajectory(
        t=traj.t - traj.t[0], xy=traj.xy, vxy=traj.vxy, source=traj.source, meta=dict(traj.meta)
    )
    out = _time_warp(shifted, rate, dt)
    out.meta["start_ramp_s"] = ramp_s
    return out
