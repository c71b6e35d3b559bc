"""Pendulum swing-up with the dynamics of gymnasium's Pendulum-v1 (g 10, m 1, l 1, dt 0.05, torque
+-2, speed clipped to +-8), written out here (gymnasium is not a dependency). theta = 0 is upright; the
episode starts hanging down. Each action is held for `substeps` simulator steps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PendulumConfig:
    g: float = 10.0
    m: float = 1.0
    l: float = 1.0  # noqa: E741 (gymnasium's name)
    dt: float = 0.05
    max_torque: float = 2.0
    max_speed: float = 8.0
    substeps: int = 3  # the GPflow PILCO example's SUBS=3: one action per 0.15 s
    init_std: float = 0.05  # start spread around hanging down (rad, rad/s)


class Pendulum:
    def __init__(self, config: PendulumConfig | None = None, seed: int = 0):
        self.config = config or PendulumConfig()
        self.rng = np.random.default_rng(seed)
        self.state = np.array([np.pi, 0.0])

    @property
    def control_dt(self) -> float:
        return self.config.dt * self.config.substeps

    def reset(self) -> np.ndarray:
        self.state = np.array([np.pi, 0.0]) + self.config.init_std * self.rng.standard_normal(2)
        return self.state.copy()

    def step(self, u: float) -> np.ndarray:
        c = self.config
        u = float(np.clip(u, -c.max_torque, c.max_torque))
        th, thd = self.state
        for _ in range(c.substeps):
            thd = thd + (3.0 * c.g / (2.0 * c.l) * np.sin(th) + 3.0 / (c.m * c.l**2) * u) * c.dt
            thd = float(np.clip(thd, -c.max_speed, c.max_speed))
            th = th + thd * c.dt
        self.state = np.array([th, thd])
        return self.state.copy()

    def gym_reward(self, state: np.ndarray, u: float) -> float:
        """Pendulum-v1's reward formula for one action, on the state given (`run_episode` passes the
        state after the action, where gym scores the one before it) and summed over the actions."""
        th = (state[0] + np.pi) % (2 * np.pi) - np.pi
        return -(th**2 + 0.1 * state[1] ** 2 + 0.001 * u**2)
