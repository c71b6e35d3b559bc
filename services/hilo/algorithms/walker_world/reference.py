"""The reference rollator: where a passive rollator pushed by this user would be.

Ideal: ahead of the CoM along the walking direction, at separation
`clip(step_length + offset_m, min_sep_m, max_sep_m)` (step length = half the stride; offset 0.15 m,
the paper's mean difference between human-rollator distance and stride length) and bearing 0. The
actual separation and bearing (the rollator's direction from the CoM, relative to the walking
direction) follow the ideal through a first-order lag of `tau_s` (hands on the handles), discretised
exactly (alpha = 1 - exp(-dt / tau)). The rollator frame points away from the user along that
bearing (the handles are held symmetrically), so its heading is walking direction + bearing.
(v, w) are the forward projection of its velocity and its turn rate (central differences).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hilo.algorithms.walker_world.geometry import heading_from_velocity, wrap
from hilo.data.trajectory import lowpass

#: The cutoff of the sway-free reference (ReferenceConfig.walk_cutoff_hz's default)
SWAY_FREE_CUTOFF_HZ = 0.3


@dataclass
class ReferenceConfig:
    offset_m: float = 0.15  # paper: separation - stride-derived length, mean delta l = 0.15 m
    min_sep_m: float = 0.45  # a rollator's frame cannot come closer to the CoM
    max_sep_m: float = 0.90  # arms' reach on the handles
    tau_s: float = 0.3  # hands on handles: the frame follows the body within ~a third of a step
    min_speed_mps: float = 0.1  # below this the walking direction is held (standstill)
    default_step_m: float = 0.35  # step length before the first measured stride
    # The walking direction: the CoM velocity low-passed (zero-phase, 2nd-order Butterworth) at this
    # cutoff, below the stride frequency (the slowest simulated users stride at ~0.5 Hz): the direction
    # of progression. 0 takes the velocity's own direction, the reference until 2026-12-21
    # (`hilo eval following --swaying-reference`): the pelvis sways sideways once per stride, and that
    # direction swung the rollator round its user, which a rollator on the user's hands does not do. On
    # the 5 held-out walking trials under the ataxic profile (6 cm sway) its bearing reached 2.65 rad and
    # its turn rate 1.07 rad/s rms (0.33 on the normal walks, which go straight); at 0.3 Hz 0.19 rad and
    # 0.16 rad/s (normal: 0.10), while on 12 held-out ETH/UCY tracks, which turn, the normal profile's
    # rollator moved by 2 cm rms. The models trained against it: the coupling forecaster (its bearing
    # now nearly constant) and the policy, whose demonstrations need corrective copies to learn to turn
    # back to the user (DemoConfig.corrective_label "tracking": without them it hardly turned, 0.00-0.07
    # rad/s on a training track where this reference turned at up to 0.5).
    # Within ~0.5 s of a walk's ends the filter sees part of a sway cycle only (a 6 cm sway at 0.5 m/s
    # can set it 0.3 rad off), and across a freeze it blends in the direction walked after it.
    walk_cutoff_hz: float = SWAY_FREE_CUTOFF_HZ


@dataclass
class ReferencePath:
    t: np.ndarray
    pose: np.ndarray  # (N, 3) x, y, theta of the rollator frame centre
    separation: np.ndarray  # (N,) m
    bearing: np.ndarray  # (N,) rad, relative to the walking direction
    ideal_separation: np.ndarray
    v: np.ndarray  # (N,) m/s forward
    w: np.ndarray  # (N,) rad/s
    v_lateral: np.ndarray  # (N,) m/s sideways (a unicycle cannot do this; should stay small)
    step_length: np.ndarray  # (N,) m, the step length the ideal separation was made from


def ideal_separation(step_length_m, cfg: ReferenceConfig | None = None):
    """Where a pushed rollator settles ahead of the CoM: the step length (half the stride) plus the
    offset, clipped (scalar or array). The one rule: the simulator's reference and the intention
    service's desired coupling both use it."""
    cfg = cfg or ReferenceConfig()
    return np.clip(np.asarray(step_length_m, dtype=float) + cfg.offset_m, cfg.min_sep_m, cfg.max_sep_m)


def walking_direction(t: np.ndarray, com_v: np.ndarray, cfg: ReferenceConfig | None = None) -> np.ndarray:
    """The user's direction of progression (N,), unwrapped, held through standstill (see ReferenceConfig)."""
    cfg = cfg or ReferenceConfig()
    v = np.asarray(com_v, dtype=float)
    if cfg.walk_cutoff_hz <= 0 or len(t) < 3:
        return heading_from_velocity(v, min_speed=cfg.min_speed_mps)
    smooth = lowpass(v, 1.0 / float(np.median(np.diff(t))), cfg.walk_cutoff_hz, order=2)
    # standing is the user's own speed, not the smoothed one: a user who stops and sways in place
    # would otherwise turn the smoothed velocity towards the sway while it decays
    moving = np.hypot(v[:, 0], v[:, 1]) >= cfg.min_speed_mps
    return heading_from_velocity(np.where(moving[:, None], smooth, 0.0), min_speed=cfg.min_speed_mps)


def reference_rollator(
    t: np.ndarray,
    com: np.ndarray,
    com_v: np.ndarray,
    step_length: np.ndarray | float,
    cfg: ReferenceConfig | None = None,
) -> ReferencePath:
    cfg = cfg or ReferenceConfig()
    n = len(t)
    walk = walking_direction(t, com_v, cfg)
    step = np.broadcast_to(np.asarray(step_length, dtype=float), (n,))
    ideal = ideal_separation(step, cfg)
    sep = np.empty(n)
    psi = np.empty(n)  # world angle of the rollator as seen from the CoM
    sep[0], psi[0] = ideal[0], walk[0]
    for i in range(1, n):
        a = 1.0 - np.exp(-(t[i] - t[i - 1]) / cfg.tau_s)
        sep[i] = sep[i - 1] + a * (ideal[i] - sep[i - 1])
        psi[i] = psi[i - 1] + a * wrap(walk[i] - psi[i - 1])
    xy = com + sep[:, None] * np.stack([np.cos(psi), np.sin(psi)], axis=1)
    theta = psi
    vel = np.gradient(xy, t, axis=0)
    v = vel[:, 0] * np.cos(theta) + vel[:, 1] * np.sin(theta)
    vl = -vel[:, 0] * np.sin(theta) + vel[:, 1] * np.cos(theta)
    w = np.gradient(np.unwrap(theta), t)
    return ReferencePath(
        t=t,
        pose=np.column_stack([xy, wrap(theta)]),
        separation=sep,
        bearing=wrap(psi - walk),
        ideal_separation=ideal,
        v=v,
        w=w,
        v_lateral=vl,
        step_length=np.array(step),
    )


def reference_for_user(user, cfg: ReferenceConfig | None = None) -> ReferencePath:
    """The reference rollator of a `UserMotion`, with its latest measured step length."""
    cfg = cfg or ReferenceConfig()
    return reference_rollator(user.t, user.com, user.com_v, user.current_step_length(cfg.default_step_m), cfg)
