"""Pure drive algorithms: differential-drive mixing, last-step velocity/acceleration limits,
stale-command ramp to standstill, the joint's torque limiter, and wheel odometry.

No bus, no clock: every time is an argument (monotonic seconds). Used by ``hilo.drive``.

Conventions: the robot frame has x forward, y left, yaw counter-clockwise; v [m/s] forward speed,
w [rad/s] yaw rate; wheel speeds [rad/s] are positive when the wheel rolls the robot forward
(mirrored motors are handled in the actuator, not here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class DiffDriveGeometry:
    wheel_radius_m: float = 0.1  # a 0.2 m drive wheel, the common size on rollators
    track_width_m: float = 0.5  # wheel centre distance; rollator frames are ~0.55-0.65 m wide

    def validate(self) -> None:
        if not (self.wheel_radius_m > 0 and self.track_width_m > 0):
            raise ValueError(
                f"wheel_radius_m = {self.wheel_radius_m} and track_width_m = {self.track_width_m} must be "
                "positive: measure them on the robot (0: not measured yet)"
            )


@dataclass
class DriveLimits:
    max_speed_mps: float = 1.5  # the real walks the simulator plays reach 1.2-1.6 m/s; a rollator that
    # cannot keep its user's pace is walked into
    # a walking turn: the planner's w_max (1.2 rad/s, which its rollouts take as reachable); the
    # reference rollator of the demo walk needs up to 1.75 rad/s (p99) in its U-turn
    max_yaw_rate_radps: float = 1.2
    max_accel_mps2: float = 0.8  # a user sets off at ~0.5-1 m/s^2; the rollator must keep ahead
    max_decel_mps2: float = 0.5  # never stop dead in front of the user (DESIGN.md, Safety)
    # the frame's edge (the wheels and handles, half a track out: 0.25 m) accelerates at most
    # 3.0 x 0.25 = 0.75 m/s^2 in a turn, within max_accel. 1.0 rad/s^2 was measured to make the
    # live chain weave: the planner's unicycle rollouts take a turn rate as reached at once, and
    # 1.0 rad/s^2 lagged its commands by 0.44 s (lateral RMSE 0.42 m on the demo walk's straight,
    # 0.14 m at 3.0 in the stepped evaluation)
    max_yaw_accel_radps2: float = 3.0
    # per wheel: 1.6 m/s at r = 0.1 m; the twist limits above bind first in straight driving
    max_wheel_speed_radps: float = 16.0
    # per wheel: (0.8 m/s^2 + 3.0 rad/s^2 x 0.25 m) / 0.1 m = 15.5 rad/s^2, with a little room
    max_wheel_accel_radps2: float = 16.0
    # the stale ramp brakes below max_decel: the wheel's own velocity loop (a PI, as ODrive's)
    # overshoots a deceleration step by ~6 %, and the wheel itself must stay within max_decel
    stale_decel_mps2: float = 0.4
    stale_after_s: float = 0.1  # issue 3: commands older than 100 ms are stale
    # a tick gap longer than this (drive stalled) may not turn into one big velocity step
    max_dt_s: float = 0.05

    def validate(self) -> None:
        for k, v in self.__dict__.items():
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"drive limit {k} = {v!r} must be positive and finite")
        if self.stale_decel_mps2 > self.max_decel_mps2:
            raise ValueError("stale_decel_mps2 may not exceed max_decel_mps2")


def twist_to_wheels(v: float, w: float, g: DiffDriveGeometry) -> tuple[float, float]:
    """(v, w) -> (left, right) wheel speeds in rad/s."""
    half = 0.5 * g.track_width_m
    return (v - w * half) / g.wheel_radius_m, (v + w * half) / g.wheel_radius_m


def wheels_to_twist(left: float, right: float, g: DiffDriveGeometry) -> tuple[float, float]:
    """(left, right) wheel speeds in rad/s -> (v, w)."""
    r = g.wheel_radius_m
    return 0.5 * r * (left + right), r * (right - left) / g.track_width_m


def slew(prev: float, target: float, up: float, down: float, dt: float) -> float:
    """Move prev towards target by at most up*dt while |x| grows and down*dt while it shrinks; a
    sign change first stops at zero (one tick), so braking never exceeds ``down``."""
    if prev > 0.0:
        if target >= prev:
            return min(target, prev + up * dt)
        nxt = max(target, prev - down * dt)
        return max(nxt, 0.0)
    if prev < 0.0:
        if target <= prev:
            return max(target, prev - up * dt)
        nxt = min(target, prev + down * dt)
        return min(nxt, 0.0)
    return max(-up * dt, min(up * dt, target))


#: Rounding room on the wheel speed limit (rad/s): a wheel put on its limit by one tick must not
#: read as beyond it on the next.
_SPEED_SLACK = 1e-9


def _finite_or_zero(x: float) -> float:
    return float(x) if isinstance(x, int | float) and math.isfinite(x) else 0.0


@dataclass(frozen=True, slots=True)
class WheelSetpoint:
    v_mps: float
    w_radps: float
    left_radps: float
    right_radps: float


class TwistLimiter:
    """Enforces speed and acceleration limits on (v, w) and per wheel; state = the last output.

    Order: clamp the target to the speed limits (v, w, then wheels, scaling v and w together so the
    curvature is kept); slew v and w to it within the accel/decel limits; where that step would take
    a wheel beyond its speed limit, shorten the turn-rate step (else the speed step) just enough;
    mix to wheels; last, cut the whole step from the previous wheel speeds by one factor in [0, 1] so
    that no wheel exceeds its acceleration limit (one common factor also scales the v and w steps, so
    it never makes them exceed theirs).

    Braking on fresh commands is limited on v (max_decel, the frame's centre) and per wheel by the
    wheel acceleration limit: a stop commanded in a turn, (0.8 m/s, 1 rad/s) -> (0, 0), slows the outer
    wheel's rim at 1.25 m/s^2 (v's 0.5 and the turn rate's share). Capping every wheel's braking at
    max_decel was tried (2026-12-25) and taken out: the planner's speed changes tick to tick, so the cap
    held its turn rate back (make demo: the base's fitted response 45-50 ms + 0.10 s, w residual 0.155
    rad/s, against 35 ms + 0.03 s, 0.039 without). The stale ramp and a fault brake every wheel within
    the ramp (`brake`).

    Why one axis at a time for the speed limit: a common factor is 0 whenever a wheel sits at its
    limit and the step pushes it further out at all, and then nothing moves. A wheel sits there after
    any turn at full speed (its target clamped onto the limit), and the turn-rate slew can add more to
    the outer wheel than the speed slew takes off it: commanded from (1.33 m/s, 1.07 rad/s) to
    (0, 1.2), the whole step was cut for as long as the command lasted, the rollator held 1.33 m/s
    and only the stale ramp could stop it. The target is within the limits, so shortening one of the
    two steps always leaves room to move towards it.
    """

    def __init__(self, geometry: DiffDriveGeometry, limits: DriveLimits) -> None:
        geometry.validate()
        limits.validate()
        self.g = geometry
        self.lim = limits
        self.left = 0.0
        self.right = 0.0

    def reset(self, left_radps: float = 0.0, right_radps: float = 0.0) -> None:
        self.left, self.right = _finite_or_zero(left_radps), _finite_or_zero(right_radps)

    @property
    def output(self) -> WheelSetpoint:
        v, w = wheels_to_twist(self.left, self.right, self.g)
        return WheelSetpoint(v, w, self.left, self.right)

    def clamp_target(self, v: float, w: float) -> tuple[float, float]:
        lim = self.lim
        v = max(-lim.max_speed_mps, min(lim.max_speed_mps, _finite_or_zero(v)))
        w = max(-lim.max_yaw_rate_radps, min(lim.max_yaw_rate_radps, _finite_or_zero(w)))
        wl, wr = twist_to_wheels(v, w, self.g)
        peak = max(abs(wl), abs(wr))
        if peak > lim.max_wheel_speed_radps:
            s = lim.max_wheel_speed_radps / peak
            v, w = v * s, w * s
        return v, w

    def update(
        self, v_target: float, w_target: float, dt: float, decel_mps2: float | None = None
    ) -> WheelSetpoint:
        """One tick of dt seconds towards the target; ``decel_mps2`` (at most max_decel) brakes
        more gently, for the stale ramp."""
        lim = self.lim
        decel = lim.max_decel_mps2 if decel_mps2 is None else min(decel_mps2, lim.max_decel_mps2)
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0.0):
            return self.output
        dt = min(dt, lim.max_dt_s)
        v_t, w_t = self.clamp_target(v_target, w_target)
        v0, w0 = wheels_to_twist(self.left, self.right, self.g)
        v1 = slew(v0, v_t, lim.max_accel_mps2, decel, dt)
        w1 = slew(w0, w_t, lim.max_yaw_accel_radps2, lim.max_yaw_accel_radps2, dt)
        if not self._within_speed(v1, w1):
            mu = self._fraction_within_speed((v1, w0), (v1, w1))  # the turn-rate step shortened
            if mu is not None:
                w1 = w0 + mu * (w1 - w0)
            else:
                nu = self._fraction_within_speed((v0, w1), (v1, w1))  # else the speed step
                if nu is not None:
                    v1 = v0 + nu * (v1 - v0)
        nl, nr = twist_to_wheels(v1, w1, self.g)
        dl, dr = nl - self.left, nr - self.right
        lam = 1.0
        step = max(abs(dl), abs(dr))
        if step > lim.max_wheel_accel_radps2 * dt:
            lam = lim.max_wheel_accel_radps2 * dt / step
        for prev, d in ((self.left, dl), (self.right, dr)):
            new = prev + lam * d
            # neither shortening fitted (the last wheel speeds were outside the limit: a reset): cut
            # only a step that takes a wheel beyond its speed limit further out
            if abs(new) > lim.max_wheel_speed_radps + _SPEED_SLACK and abs(new) > abs(prev) and d != 0.0:
                bound = math.copysign(lim.max_wheel_speed_radps, new)
                lam = min(lam, max(0.0, (bound - prev) / d))
        self.left += lam * dl
        self.right += lam * dr
        return self.output

    def _within_speed(self, v: float, w: float) -> bool:
        wl, wr = twist_to_wheels(v, w, self.g)
        return max(abs(wl), abs(wr)) <= self.lim.max_wheel_speed_radps + _SPEED_SLACK

    def _fraction_within_speed(self, a: tuple[float, float], b: tuple[float, float]) -> float | None:
        """The largest f in [0, 1] whose twist a + f (b - a) keeps both wheels within their speed limit
        (wheel speeds are linear in the twist); None when a itself does not."""
        if not self._within_speed(*a):
            return None
        bound = self.lim.max_wheel_speed_radps
        f = 1.0
        for wa, wb in zip(twist_to_wheels(*a, self.g), twist_to_wheels(*b, self.g), strict=True):
            if abs(wb) > bound:
                edge = math.copysign(bound, wb)
                f = min(f, max(0.0, (edge - wa) / (wb - wa)))
        return f

    def brake(self, dt: float, decel_mps2: float) -> WheelSetpoint:
        """One tick of braking to standstill along the current arc: both wheel speeds shrink by one
        factor, so that the faster wheel's rim decelerates at decel_mps2 and the slower one less, and
        the curvature is kept (as a pushed rollator rolls to a halt). Slewing v and w separately, as
        `update` does, would brake the outer wheel of a turn by the turn-rate limit as well: at
        (0.8 m/s, 1 rad/s) it slowed at 1.15 m/s^2 against a 0.4 m/s^2 ramp."""
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0.0):
            return self.output
        dt = min(dt, self.lim.max_dt_s)
        decel = min(decel_mps2, self.lim.max_decel_mps2)
        rim = max(abs(self.left), abs(self.right)) * self.g.wheel_radius_m  # the faster wheel, m/s
        scale = 0.0 if rim <= decel * dt else 1.0 - decel * dt / rim
        self.left *= scale
        self.right *= scale
        return self.output


@dataclass(frozen=True, slots=True)
class DriveSetpoint:
    """What drive sends this tick. ``stale``: no fresh command, ramping or holding at standstill;
    ``holding``: stale and at standstill."""

    v_mps: float
    w_radps: float
    left_radps: float
    right_radps: float
    stale: bool
    holding: bool


class VelocityCommandFilter:
    """Fresh (v, w) commands through the limiter; stale ones ramp to standstill and hold.

    ``command(v, w, t)`` records a command received at t (monotonic s); a non-finite command is
    rejected (counted; it does not refresh freshness, so a stream of NaN ramps down like silence)
    and so is a stamp older than the last accepted. ``update(t)`` runs once per control tick.
    """

    def __init__(self, geometry: DiffDriveGeometry | None = None, limits: DriveLimits | None = None) -> None:
        self.geometry = geometry or DiffDriveGeometry()
        self.limits = limits or DriveLimits()
        self.limiter = TwistLimiter(self.geometry, self.limits)
        self.target = (0.0, 0.0)
        self.t_command: float | None = None
        self.t_last: float | None = None
        self.rejected_count = 0
        self.stale_count = 0  # fresh -> stale transitions
        self._was_stale = True

    def command(self, v: float, w: float, t: float) -> bool:
        ok = all(isinstance(x, int | float) and math.isfinite(x) for x in (v, w, t))
        if not ok or (self.t_command is not None and t < self.t_command):
            self.rejected_count += 1
            return False
        self.target = (float(v), float(w))
        self.t_command = float(t)
        return True

    def is_stale(self, t: float) -> bool:
        return self.t_command is None or t - self.t_command > self.limits.stale_after_s

    def update(self, t: float, stop: bool = False) -> DriveSetpoint:
        """The setpoint at t. ``stop``: brake to standstill on the stale ramp whatever the commands
        say (an axis dropped out, or drive shuts down): reported as stale."""
        dt = 0.0 if self.t_last is None else t - self.t_last
        if self.t_last is None or (math.isfinite(t) and t >= self.t_last):
            self.t_last = t
        stale = stop or self.is_stale(t)
        if stale and not self._was_stale:
            self.stale_count += 1
        self._was_stale = stale
        if stale:
            out = self.limiter.brake(dt, self.limits.stale_decel_mps2)
        else:
            out = self.limiter.update(self.target[0], self.target[1], dt)
        holding = stale and out.left_radps == 0.0 and out.right_radps == 0.0
        return DriveSetpoint(out.v_mps, out.w_radps, out.left_radps, out.right_radps, stale, holding)


@dataclass
class TorqueLimits:
    max_torque_nm: float = 10.0  # issue 3: the assisted joint's torque limit, +-10 N m
    stale_after_s: float = 0.1  # as for the wheels
    # Software end stops of the joint's range of motion (rad, the encoder's joint angle). A learnt policy
    # can push where its model never saw data (`hilo eval assist`'s docstring: a policy drove the arm
    # backwards to -3.8 rad against the subject); a real joint must never drive its user out of range.
    # Torque outward fades linearly to zero over `end_zone_rad` before a stop and is zero beyond it;
    # torque back into the range is never cut. With a stop set and no joint angle known, no torque.
    # None: no stop (the range is the user's and the device's: set it per deployment).
    min_angle_rad: float | None = None
    max_angle_rad: float | None = None
    end_zone_rad: float = 0.1
    # An encoder estimate older than this is no joint angle (the ODrive sends one every 10 ms)
    angle_stale_s: float = 0.05


@dataclass(frozen=True, slots=True)
class TorqueSetpoint:
    torque_nm: float
    stale: bool
    end_stop: bool = False  # an end stop cut the torque
    angle_unknown: bool = False  # end stops are set and no fresh joint angle came: no torque at all


class TorqueCommandFilter:
    """The joint's variant: torque clamped to +-max, zero as soon as commands are stale, outward torque
    cut at the range-of-motion end stops."""

    def __init__(self, limits: TorqueLimits | None = None) -> None:
        self.limits = lim = limits or TorqueLimits()
        if not (math.isfinite(lim.max_torque_nm) and lim.max_torque_nm > 0):
            raise ValueError("max_torque_nm must be positive")
        for name in ("min_angle_rad", "max_angle_rad"):
            v = getattr(lim, name)
            if v is not None and not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite angle or None, got {v!r}")
        if (
            lim.min_angle_rad is not None
            and lim.max_angle_rad is not None
            and lim.min_angle_rad >= lim.max_angle_rad
        ):
            raise ValueError(
                f"min_angle_rad {lim.min_angle_rad} must be below max_angle_rad {lim.max_angle_rad}"
            )
        if not (math.isfinite(lim.end_zone_rad) and lim.end_zone_rad >= 0):
            raise ValueError("end_zone_rad must be >= 0")
        if not (math.isfinite(lim.angle_stale_s) and lim.angle_stale_s > 0):
            raise ValueError("angle_stale_s must be positive")
        # an infinite or NaN timeout would hold the last torque for ever once assist is gone
        if not (
            isinstance(lim.stale_after_s, int | float)
            and math.isfinite(lim.stale_after_s)
            and lim.stale_after_s > 0
        ):
            raise ValueError(f"stale_after_s must be positive and finite, got {lim.stale_after_s!r}")
        self.end_stops = lim.min_angle_rad is not None or lim.max_angle_rad is not None
        self.target = 0.0
        self.t_command: float | None = None
        self.rejected_count = 0

    def command(self, torque_nm: float, t: float) -> bool:
        ok = all(isinstance(x, int | float) and math.isfinite(x) for x in (torque_nm, t))
        if not ok or (self.t_command is not None and t < self.t_command):
            self.rejected_count += 1
            return False
        self.target = float(torque_nm)
        self.t_command = float(t)
        return True

    def update(self, t: float, angle_rad: float | None = None) -> TorqueSetpoint:
        """The torque to apply now; `angle_rad`: the joint's latest angle (needed with end stops)."""
        stale = self.t_command is None or t - self.t_command > self.limits.stale_after_s
        m = self.limits.max_torque_nm
        tau = 0.0 if stale else max(-m, min(m, self.target))
        if not self.end_stops or tau == 0.0:
            return TorqueSetpoint(tau, stale)
        if angle_rad is None or not math.isfinite(angle_rad):
            return TorqueSetpoint(0.0, stale, end_stop=True, angle_unknown=True)
        scale = self._outward_scale(tau, angle_rad)
        return TorqueSetpoint(tau * scale, stale, end_stop=scale < 1.0)

    def _outward_scale(self, tau: float, angle: float) -> float:
        lim = self.limits
        # distance left to the stop that this torque pushes towards
        if tau > 0 and lim.max_angle_rad is not None:
            room = lim.max_angle_rad - angle
        elif tau < 0 and lim.min_angle_rad is not None:
            room = angle - lim.min_angle_rad
        else:
            return 1.0
        if room <= 0.0:
            return 0.0  # at or past the stop
        return 1.0 if room >= lim.end_zone_rad else room / lim.end_zone_rad


@dataclass(frozen=True, slots=True)
class Odometry:
    t: float
    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    w_radps: float


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class DiffDriveOdometry:
    """Unicycle odometry from wheel encoder positions (pose) and velocities (twist)."""

    def __init__(self, geometry: DiffDriveGeometry | None = None) -> None:
        self.g = geometry or DiffDriveGeometry()
        self.g.validate()
        self.x = self.y = self.theta = 0.0
        self._last: tuple[float, float, float] | None = None  # (t, left_pos, right_pos)
        self.state: Odometry | None = None
        self.skipped_count = 0

    def reset(self, x: float = 0.0, y: float = 0.0, theta: float = 0.0) -> None:
        self.x, self.y, self.theta = x, y, wrap_angle(theta)
        self._last = None
        self.state = None

    def update(
        self,
        left_pos_rad: float,
        right_pos_rad: float,
        left_vel_radps: float,
        right_vel_radps: float,
        t: float,
    ) -> Odometry | None:
        vals = (left_pos_rad, right_pos_rad, left_vel_radps, right_vel_radps, t)
        if not all(math.isfinite(x) for x in vals) or (self._last is not None and t < self._last[0]):
            self.skipped_count += 1
            return self.state
        if self._last is not None:
            r = self.g.wheel_radius_m
            dl = r * (left_pos_rad - self._last[1])
            dr = r * (right_pos_rad - self._last[2])
            ds = 0.5 * (dl + dr)
            dth = (dr - dl) / self.g.track_width_m
            mid = self.theta + 0.5 * dth  # midpoint rule: exact for straight lines, O(dth^3) on arcs
            self.x += ds * math.cos(mid)
            self.y += ds * math.sin(mid)
            self.theta = wrap_angle(self.theta + dth)
        self._last = (t, left_pos_rad, right_pos_rad)
        v, w = wheels_to_twist(left_vel_radps, right_vel_radps, self.g)
        self.state = Odometry(t, self.x, self.y, self.theta, v, w)
        return self.state
