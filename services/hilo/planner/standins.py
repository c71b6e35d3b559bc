"""Stand-ins for the parts of the walker loop that other branches are still writing, each flagged as
such wherever its output is used:

- `NoisyTruthTracker`: stands in for the leg tracker (`legtracking.PersonTracker`): the simulator's
  ground-truth CoM state plus coloured noise, and the stride lengths of the heel strikes the world
  reports (the tracker's gait analysis). Noise: first-order autoregressive (correlation time
  `tau_s`), so errors persist over a few scans as a filter's do, with the sd below.
- `cv_forecast`: stands in for the HuMIM forecast: constant velocity over the T steps.
- `stride_coupling`: stands in for the coupling forecast: separation = step length + 0.15 m
  (the paper's delta l, clipped as the reference rollator clips it), bearing 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hilo.algorithms.walker_world.reference import ReferenceConfig, ideal_separation

FLAG_TRACKER = "stand-in tracker: ground truth + noise"
FLAG_FORECAST = "stand-in forecast: constant velocity + stride-length coupling"


@dataclass
class EstimateNoise:
    pos_sd_m: float = 0.03  # CoM from two tracked legs; a leg tracker's centroid is ~2-8 cm off
    vel_sd_mps: float = 0.08  # finite differences of those positions, filtered
    tau_s: float = 0.15  # a filter's error persists for about a step's swing


def _ar1(n: int, dims: int, dt: float, sd: float, tau: float, rng: np.random.Generator) -> np.ndarray:
    a = float(np.exp(-dt / tau)) if tau > 0 else 0.0
    e = rng.standard_normal((n, dims)) * sd * np.sqrt(1 - a * a)
    out = np.empty_like(e)
    out[0] = rng.standard_normal(dims) * sd
    for k in range(1, n):
        out[k] = a * out[k - 1] + e[k]
    return out


def noisy_states(
    com: np.ndarray, com_v: np.ndarray, dt: float, noise: EstimateNoise, rng: np.random.Generator
) -> np.ndarray:
    """(N, 4) [x, y, vx, vy]: the truth plus the stand-in tracker's noise, for a whole path."""
    n = len(com)
    p = com + _ar1(n, 2, dt, noise.pos_sd_m, noise.tau_s, rng)
    v = com_v + _ar1(n, 2, dt, noise.vel_sd_mps, noise.tau_s, rng)
    return np.concatenate([p, v], axis=1)


class NoisyTruthTracker:
    """Online: one ground-truth tick in, one estimate [x, y, vx, vy] and the latest step length out."""

    def __init__(
        self, dt: float, noise: EstimateNoise | None = None, seed: int = 0, default_step_m: float = 0.35
    ):
        self.noise = noise or EstimateNoise()
        self.dt = dt
        self.rng = np.random.default_rng(seed)
        self.a = float(np.exp(-dt / self.noise.tau_s)) if self.noise.tau_s > 0 else 0.0
        self.err = np.concatenate(
            [
                self.rng.standard_normal(2) * self.noise.pos_sd_m,
                self.rng.standard_normal(2) * self.noise.vel_sd_mps,
            ]
        )
        self.step_m = default_step_m

    def update(self, truth) -> tuple[np.ndarray, float]:
        sd = np.array([self.noise.pos_sd_m] * 2 + [self.noise.vel_sd_mps] * 2)
        self.err = self.a * self.err + self.rng.standard_normal(4) * sd * np.sqrt(1 - self.a**2)
        for h in truth.heel_strikes:
            if h.stride_length_m is not None:
                self.step_m = h.stride_length_m / 2
        return np.concatenate([truth.user_com, truth.user_v]) + self.err, self.step_m


def cv_forecast(state: np.ndarray, horizon: int, dt: float) -> np.ndarray:
    """States t+1..t+T (T, 4) at constant velocity from `state` [x, y, vx, vy]."""
    k = np.arange(1, horizon + 1)[:, None] * dt
    out = np.tile(np.asarray(state, float), (horizon, 1))
    out[:, :2] += k * out[:, 2:4]
    return out


def stride_coupling(step_m: float, horizon: int, ref: ReferenceConfig | None = None) -> np.ndarray:
    """(T, 2) [separation, bearing]: step length + offset, clipped as the reference does; bearing 0."""
    sep = float(ideal_separation(step_m, ref or ReferenceConfig()))  # the one rule, the reference's
    return np.tile([sep, 0.0], (horizon, 1))
