"""The planner's smooth stop, one tick of it: what `hilo planner` commands while the forecast is stale
or the user lost, and what the stepped closed loop of `hilo eval following` applies then too (so the
evaluation sees what the live chain does after a loss). Pure: no bus, no clock."""

from __future__ import annotations

import math


def smooth_stop_step(
    v: float, w: float, dt: float, decel_mps2: float, w_decay_per_s: float
) -> tuple[float, float]:
    """The command one tick of dt later: the speed ramps towards zero at decel_mps2 (never through
    it), the turn rate decays exponentially and snaps to zero below 1e-3 rad/s."""
    v = math.copysign(max(0.0, abs(v) - decel_mps2 * dt), v)
    w = w * math.exp(-w_decay_per_s * dt)
    if abs(w) < 1e-3:
        w = 0.0
    return v, w
