"""Drive's control core, without any bus: commands in, setpoints and watchdog feeds out to
:class:`~hilo.canbus.actuator.Actuator` objects, odometry back from their encoder estimates.

- :class:`DriveController`: the walker's two wheel axes, velocity mode.
- :class:`JointDriveController`: the assisted joint's one axis, torque mode.

The service around them (``hilo drive``) calls ``start(t)`` once, ``command(...)`` for every
command sample, ``tick(t)`` at its control rate (100 Hz: the encoder-estimate rate) and ``stop()``
on a clean shutdown. Every ``tick`` while started sends one setpoint per axis and feeds each axis'
watchdog, fresh command, ramp and hold alike: the watchdog only catches drive itself dying or
hanging. Times are monotonic seconds, passed in.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from hilo.algorithms.drive_control import (
    DiffDriveGeometry,
    DiffDriveOdometry,
    DriveLimits,
    DriveSetpoint,
    Odometry,
    TorqueCommandFilter,
    TorqueLimits,
    TorqueSetpoint,
    VelocityCommandFilter,
)
from hilo.canbus.actuator import Actuator, AxisEstimate, ControlKind

log = logging.getLogger(__name__)


@dataclass
class DriveConfig:
    geometry: DiffDriveGeometry = field(default_factory=DiffDriveGeometry)
    limits: DriveLimits = field(default_factory=DriveLimits)
    # a watchdog expiry latched while drive was dead must be cleared to arm again after a restart
    clear_errors_on_start: bool = True
    # estimates older than this (3 missed 10 ms cycles and more) do not move odometry
    estimate_timeout_s: float = 0.05


@dataclass(frozen=True, slots=True)
class DriveStatus:
    t: float
    setpoint: DriveSetpoint
    odometry: Odometry | None
    armed: tuple[bool, bool]  # from the last heartbeats (left, right)
    errors: tuple[int, int]
    estimates_fresh: bool
    in_control: bool


class DriveController:
    """Differential drive over two velocity-mode actuators (left, right)."""

    def __init__(self, left: Actuator, right: Actuator, config: DriveConfig | None = None) -> None:
        self.config = config or DriveConfig()
        self.left, self.right = left, right
        self.filter = VelocityCommandFilter(self.config.geometry, self.config.limits)
        self.odometry = DiffDriveOdometry(self.config.geometry)
        self.in_control = False
        self.tick_count = 0
        self._odom_stamps: tuple[float, float] | None = None
        self._arming = _Arming(ControlKind.VELOCITY, self.config.clear_errors_on_start)

    @property
    def actuators(self) -> tuple[Actuator, Actuator]:
        return self.left, self.right

    def start(self, t: float) -> None:
        """Clear latched errors (if configured) and arm both axes in velocity mode at zero."""
        for a in self.actuators:
            if self.config.clear_errors_on_start:
                a.clear_errors()
            a.arm(ControlKind.VELOCITY)
        self.filter.limiter.reset()
        self.filter.t_last = t
        self.in_control = True
        self._arming.started(t)
        log.info("drive armed (velocity mode) at t=%.3f", t)

    def command(self, v_mps: float, w_radps: float, t: float) -> bool:
        """A (v, w) command received at t. False when rejected (non-finite, stamp going back)."""
        return self.filter.command(v_mps, w_radps, t)

    def tick(self, t: float) -> DriveStatus:
        sp = self.filter.update(t)
        if self.in_control:
            self._arming.retry(self.actuators, t)
            self.left.set_velocity(sp.left_radps)
            self.right.set_velocity(sp.right_radps)
            for a in self.actuators:
                a.feed_watchdog()
        self.tick_count += 1
        fresh = self._update_odometry(t)
        st_l, st_r = self.left.status(), self.right.status()
        return DriveStatus(
            t=t,
            setpoint=sp,
            odometry=self.odometry.state,
            armed=(bool(st_l and st_l.armed), bool(st_r and st_r.armed)),
            errors=(st_l.error if st_l else 0, st_r.error if st_r else 0),
            estimates_fresh=fresh,
            in_control=self.in_control,
        )

    def _update_odometry(self, t: float) -> bool:
        el, er = self.left.estimate(), self.right.estimate()
        if el is None or er is None:
            return False
        fresh = _fresh(el, t, self.config.estimate_timeout_s) and _fresh(
            er, t, self.config.estimate_timeout_s
        )
        stamps = (el.stamp_s, er.stamp_s)
        if fresh and stamps != self._odom_stamps:
            self._odom_stamps = stamps
            self.odometry.update(el.pos_rad, er.pos_rad, el.vel_radps, er.vel_radps, max(stamps))
        return fresh

    def stop(self) -> None:
        """Disarm both axes and stop sending (a clean shutdown, after the ramp has reached hold)."""
        for a in self.actuators:
            a.disarm()
        self.in_control = False
        log.info("drive disarmed")

    def estop(self) -> None:
        for a in self.actuators:
            a.estop()
        self.in_control = False


class _Arming:
    """Arms the axes until each has reported closed-loop control once: the drive may start before
    the ODrives answer (power-up, a simulator still loading), and an arm request sent into silence is
    lost. Once every axis has been armed, a later disarm (watchdog, error, estop) is never undone
    here: it means something went wrong, and re-arming is a person's decision (restart drive)."""

    def __init__(self, kind: ControlKind, clear_errors: bool, retry_s: float = 0.5) -> None:
        self.kind, self.clear_errors, self.retry_s = kind, clear_errors, retry_s
        self.done = False
        self._last = -math.inf

    def started(self, t: float) -> None:
        self.done, self._last = False, t

    def retry(self, actuators: tuple[Actuator, ...], t: float) -> None:
        if self.done:
            return
        if all((st := a.status()) is not None and st.armed for a in actuators):
            self.done = True
            log.info("every axis reports closed-loop control")
            return
        if t - self._last >= self.retry_s:
            self._last = t
            for a in actuators:
                st = a.status()
                if st is None or not st.armed:
                    if self.clear_errors:
                        a.clear_errors()
                    a.arm(self.kind)


def _fresh(e: AxisEstimate, t: float, timeout: float) -> bool:
    return math.isfinite(e.stamp_s) and t - e.stamp_s <= timeout


@dataclass
class JointDriveConfig:
    limits: TorqueLimits = field(default_factory=TorqueLimits)
    clear_errors_on_start: bool = True  # as DriveConfig


@dataclass(frozen=True, slots=True)
class JointStatus:
    t: float
    setpoint: TorqueSetpoint
    pos_rad: float | None
    vel_radps: float | None
    armed: bool
    error: int
    in_control: bool


class JointDriveController:
    """The assisted joint: one torque-mode actuator; stale commands give zero torque at once."""

    def __init__(self, actuator: Actuator, config: JointDriveConfig | None = None) -> None:
        self.config = config or JointDriveConfig()
        self.actuator = actuator
        self.filter = TorqueCommandFilter(self.config.limits)
        self.in_control = False
        self.tick_count = 0
        self._arming = _Arming(ControlKind.TORQUE, self.config.clear_errors_on_start)

    def start(self, t: float) -> None:
        if self.config.clear_errors_on_start:
            self.actuator.clear_errors()
        self.actuator.arm(ControlKind.TORQUE)
        self.in_control = True
        self._arming.started(t)

    def command(self, torque_nm: float, t: float) -> bool:
        return self.filter.command(torque_nm, t)

    def tick(self, t: float) -> JointStatus:
        e = self.actuator.estimate()  # the latest encoder estimate: the end stops check its angle
        fresh = e is not None and t - e.stamp_s <= self.config.limits.angle_stale_s
        sp = self.filter.update(t, e.pos_rad if fresh else None)
        if self.in_control:
            self._arming.retry((self.actuator,), t)
            self.actuator.set_torque(sp.torque_nm)
            self.actuator.feed_watchdog()
        self.tick_count += 1
        e, st = self.actuator.estimate(), self.actuator.status()
        return JointStatus(
            t=t,
            setpoint=sp,
            pos_rad=e.pos_rad if e else None,
            vel_radps=e.vel_radps if e else None,
            armed=bool(st and st.armed),
            error=st.error if st else 0,
            in_control=self.in_control,
        )

    def stop(self) -> None:
        self.actuator.disarm()
        self.in_control = False

    def estop(self) -> None:
        self.actuator.estop()
        self.in_control = False
