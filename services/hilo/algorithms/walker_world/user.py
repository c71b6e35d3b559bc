"""The simulated user: CoM truth and legs on the 28 ms grid, with per-step ground truth.

`user_from_leg_trial`: a mocap trial with its own leg markers: CoM = the pelvis centre, legs = the
trial's shins (ankle-knee at the laser height; a trial without knee markers: its feet plus the gait
model's shin offset), heel strikes detected on its
heel (or ankle) markers. `user_from_trajectory`: any CoM path (pelvis CSV, ETH/UCY track, a
profile's transformation of either): legs from the fitted gait model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hilo.algorithms.walker_world.gait import (
    GaitParams,
    GaitVariation,
    detect_heel_strikes,
    generate_legs,
    shin_from_foot,
)
from hilo.algorithms.walker_world.geometry import heading_from_velocity
from hilo.algorithms.walker_world.profiles import ProfileConfig, apply_profile
from hilo.data.trajectory import Trajectory


@dataclass
class HeelStrike:
    t: float
    leg: int  # 0 = L, 1 = R
    xy: np.ndarray
    stride_length_m: float | None  # distance from this foot's previous heel strike (None: first)


@dataclass
class UserMotion:
    t: np.ndarray  # (N,) s
    com: np.ndarray  # (N, 2) m
    com_v: np.ndarray  # (N, 2) m/s
    heading: np.ndarray  # (N,) rad, direction of travel (held through standstill)
    legs: np.ndarray  # (N, 2, 2) [L/R, xy] leg centres at shin height: what the laser sees
    feet: np.ndarray  # (N, 2, 2) heel points
    heel_strikes: list[HeelStrike]
    legs_from: str  # "markers" or "gait_model"
    source: str = ""
    meta: dict = field(default_factory=dict)

    def stride_lengths(self) -> np.ndarray:
        return np.array([h.stride_length_m for h in self.heel_strikes if h.stride_length_m is not None])

    def current_step_length(self, default: float) -> np.ndarray:
        """Per sample: half the latest completed stride (either foot); `default` before the first."""
        hs = sorted((h for h in self.heel_strikes if h.stride_length_m is not None), key=lambda h: h.t)
        times = np.array([h.t for h in hs], dtype=float)
        half = np.array([h.stride_length_m / 2 for h in hs] + [float(default)])
        # the last strike at or before each sample (of strikes at the same time, the last listed); -1:
        # none yet, which picks the default at the end of `half`
        return half[np.searchsorted(times, self.t, side="right") - 1]


def _strikes(times_pos: list[tuple[np.ndarray, np.ndarray]]) -> list[HeelStrike]:
    out = []
    for leg, (ts, ps) in enumerate(times_pos):
        prev = None
        for tt, p in zip(ts, ps, strict=False):
            out.append(
                HeelStrike(
                    float(tt), leg, np.asarray(p), None if prev is None else float(np.linalg.norm(p - prev))
                )
            )
            prev = p
    return sorted(out, key=lambda h: h.t)


def user_from_leg_trial(lt, shin_from_feet: bool = True, params: GaitParams | None = None) -> UserMotion:
    """A `hilo.data.c3d.LegTrial` as the user (its own legs). A trial without knee markers has no
    shin: with `shin_from_feet` its legs at the laser's height are its own feet plus the gait model's
    fitted shin offset over each leg's own gait phase and stride (a laser at 0.35 m does not see the
    heels); without, the foot markers themselves."""
    ev = detect_heel_strikes(lt.t, lt.com, lt.com_v, lt.foot)
    tp = [(lt.t[ev.hs[k]], lt.foot[ev.hs[k], k]) for k in range(2)]
    source = getattr(lt, "shin_source", "ankle-knee")
    legs = lt.shin
    if source != "ankle-knee" and shin_from_feet:
        legs = shin_from_foot(lt.t, lt.com_v, lt.foot, ev.hs, params)
        source = "foot+model_offset"
    return UserMotion(
        t=lt.t,
        com=lt.com,
        com_v=lt.com_v,
        heading=heading_from_velocity(lt.com_v, min_speed=0.1),
        legs=legs,
        feet=lt.foot,
        heel_strikes=_strikes(tp),
        legs_from="markers",
        source=lt.name,
        meta={"shin_source": source},
    )


def user_from_trajectory(
    traj: Trajectory,
    params: GaitParams | None = None,
    profile: ProfileConfig | None = None,
    var: GaitVariation | None = None,
) -> UserMotion:
    """Any CoM path with legs from the gait model; `profile` transforms it first."""
    params = params or GaitParams()
    meta = dict(traj.meta)
    if profile is not None:
        traj, var = apply_profile(traj, profile, params)
        meta = dict(traj.meta, profile=profile.name)
    v = traj.vxy if traj.vxy is not None else np.gradient(traj.xy, traj.t, axis=0)
    g = generate_legs(traj.t, traj.xy, v, params, var, np.random.default_rng(profile.seed if profile else 0))
    return UserMotion(
        t=traj.t,
        com=traj.xy,
        com_v=v,
        heading=heading_from_velocity(v, min_speed=0.1),
        legs=g.shin,
        feet=g.foot,
        heel_strikes=_strikes(g.heel_strikes),
        legs_from="gait_model",
        source=traj.source,
        meta=meta,
    )
