"""The rollator base: a differential drive as a unicycle with velocity and acceleration limits, and
optionally the live chain's response: a command that reaches the wheels some time after the scan it
answers, and wheels that follow their setpoint through their own velocity loop (first order)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hilo.algorithms.drive_control import DiffDriveGeometry, DriveLimits


@dataclass
class BaseConfig:
    v_max_mps: float = 1.2  # above brisk walking; a rollator user seldom exceeds 1.0 m/s
    w_max_radps: float = 1.5
    a_max_mps2: float = 1.0  # comfortable for a person holding the handles
    alpha_max_radps2: float = 3.0
    wheel_base_m: float = 0.55  # track width of a rollator; for wheel speeds
    #: Braking limit; None: a_max_mps2 (`hilo drive` brakes more gently than it sets off).
    d_max_mps2: float | None = None
    #: How long after the start of a step its command takes effect (the previous one runs until
    #: then): in the live chain, the services' computing from the scan on, drive's tick and CAN. Less
    #: than one step. 0: at once, as the paper's unicycle.
    cmd_delay_s: float = 0.0
    #: The wheels' velocity loop, as a first-order lag (time constant, s) from the limited setpoint
    #: to the base's velocity. 0: the setpoint is the velocity.
    response_tau_s: float = 0.0
    #: Integration step when either of the two above is on.
    substep_s: float = 0.002

    @classmethod
    def from_drive(
        cls, limits: DriveLimits, geometry: DiffDriveGeometry, v_max_mps: float | None = None
    ) -> BaseConfig:
        """The base as `hilo drive` limits it (its twist limits; its per-wheel ones not), so that a
        stepped closed loop moves as the live chain does; `v_max_mps` overrides the speed limit."""
        return cls(
            v_max_mps=limits.max_speed_mps if v_max_mps is None else v_max_mps,
            w_max_radps=limits.max_yaw_rate_radps,
            a_max_mps2=limits.max_accel_mps2,
            alpha_max_radps2=limits.max_yaw_accel_radps2,
            wheel_base_m=geometry.track_width_m,
            d_max_mps2=limits.max_decel_mps2,
        )


@dataclass
class BaseState:
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    v: float = 0.0
    w: float = 0.0
    #: With BaseConfig's response on: the setpoint under the drive's limits, which (v, w) lag, and the
    #: command still in effect until the next one arrives (None: the setpoint is (v, w), no command yet).
    setpoint: tuple[float, float] | None = None
    command: tuple[float, float] | None = None

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.theta)


def limit(cmd_v: float, cmd_w: float, state: BaseState, dt: float, cfg: BaseConfig) -> tuple[float, float]:
    """The (v, w) reached after `dt` towards the command under the speed and acceleration limits."""
    cv = float(np.clip(cmd_v, -cfg.v_max_mps, cfg.v_max_mps))
    cw = float(np.clip(cmd_w, -cfg.w_max_radps, cfg.w_max_radps))
    dv = cv - state.v
    a = cfg.d_max_mps2 if cfg.d_max_mps2 is not None and dv * state.v < 0 else cfg.a_max_mps2
    v = state.v + float(np.clip(dv, -a * dt, a * dt))
    w = state.w + float(np.clip(cw - state.w, -cfg.alpha_max_radps2 * dt, cfg.alpha_max_radps2 * dt))
    return v, w


def integrate(state: BaseState, v: float, w: float, dt: float) -> BaseState:
    """Exact unicycle motion at constant (v, w) over dt (an arc, a line when w ~ 0)."""
    th = state.theta
    if abs(w) < 1e-9:
        x = state.x + v * dt * np.cos(th)
        y = state.y + v * dt * np.sin(th)
    else:
        x = state.x + v / w * (np.sin(th + w * dt) - np.sin(th))
        y = state.y - v / w * (np.cos(th + w * dt) - np.cos(th))
    th2 = (th + w * dt + np.pi) % (2 * np.pi) - np.pi
    return BaseState(float(x), float(y), float(th2), float(v), float(w))


def step(state: BaseState, cmd_v: float, cmd_w: float, dt: float, cfg: BaseConfig) -> BaseState:
    if cfg.cmd_delay_s <= 0 and cfg.response_tau_s <= 0:
        v, w = limit(cmd_v, cmd_w, state, dt, cfg)
        return integrate(state, v, w, dt)
    return _step_with_response(state, (cmd_v, cmd_w), dt, cfg)


def _step_with_response(state: BaseState, cmd: tuple[float, float], dt: float, cfg: BaseConfig) -> BaseState:
    """The step in substeps: the previous command until cmd_delay_s, then `cmd`; each substep the
    setpoint moves towards the command under the limits and the velocity towards the setpoint."""
    if not 0 <= cfg.cmd_delay_s < dt:
        raise ValueError(f"cmd_delay_s must be in [0, {dt:g}) s, the step; got {cfg.cmd_delay_s:g}")
    n = max(1, int(round(dt / cfg.substep_s)))
    h = dt / n
    a = 1.0 - np.exp(-h / cfg.response_tau_s) if cfg.response_tau_s > 0 else 1.0
    sp = state.setpoint if state.setpoint is not None else (state.v, state.w)
    old = state.command if state.command is not None else sp
    s = BaseState(state.x, state.y, state.theta, state.v, state.w)
    for i in range(n):
        target = old if i * h < cfg.cmd_delay_s - 1e-12 else cmd
        sp = limit(*target, BaseState(v=sp[0], w=sp[1]), h, cfg)
        v = s.v + a * (sp[0] - s.v)
        w = s.w + a * (sp[1] - s.w)
        s = integrate(s, 0.5 * (s.v + v), 0.5 * (s.w + w), h)  # the substep's mean speeds
        s.v, s.w = v, w
    s.setpoint, s.command = sp, (float(cmd[0]), float(cmd[1]))
    return s


def wheel_speeds(v: float, w: float, cfg: BaseConfig) -> tuple[float, float]:
    """Left and right wheel ground speeds (m/s) of the differential drive."""
    return v - w * cfg.wheel_base_m / 2, v + w * cfg.wheel_base_m / 2
