"""`hilo drive`: the only process that commands motors. One instance per robot: `kind = "wheels"`
takes velocity commands on `cmd` and publishes `odom`; `kind = "joint"` takes `torque` and
publishes `joint`. The limits are enforced here, last, whatever arrives; stale commands ramp the
wheels to standstill within the deceleration limit (or set the joint torque to zero) and hold, and
the ODrive watchdog is fed for as long as this process runs and is in control. The joint can have
range-of-motion end stops (`joint.limits`, hilo.algorithms.drive_control.TorqueLimits): past them no
torque pushes further out."""

from __future__ import annotations

import contextlib
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass, field

from hilo.canbus.actuator import CanSimpleNetwork
from hilo.canbus.interfaces import CanConfig, CanConfigError
from hilo.core import keys
from hilo.core import messages as m
from hilo.core.service import BadConfiguration, Service, ServiceConfig, run
from hilo.drive.controller import (
    DriveConfig,
    DriveController,
    DriveStatus,
    JointDriveConfig,
    JointDriveController,
    JointStatus,
    Phase,
)

log = logging.getLogger(__name__)


@dataclass
class DriveServiceConfig(ServiceConfig):
    kind: str = "wheels"  # wheels | joint
    can: CanConfig = field(default_factory=lambda: CanConfig(interface="remote"))
    tick_hz: float = 100.0  # setpoints and watchdog feeds; ODrive's encoder estimates come at 100 Hz
    left_node: int = 0
    right_node: int = 1
    right_direction: int = -1  # the right motor is mirrored on the frame
    joint_node: int = 2
    gear_ratio: float = 1.0  # motor turns per output turn
    wheels: DriveConfig = field(default_factory=DriveConfig)
    joint: JointDriveConfig = field(default_factory=JointDriveConfig)
    #: On SIGTERM drive ramps the wheels to standstill (never stop dead in front of the user) and holds
    #: before it disarms, for at most shutdown_time_s(); this margin covers late ticks
    shutdown_margin_s: float = 0.2

    def validate(self) -> None:
        """A configuration drive cannot run: raise ValueError saying which setting and why."""
        if self.kind not in ("wheels", "joint"):
            raise ValueError(f"kind must be wheels or joint, got {self.kind!r}")
        if not (isinstance(self.tick_hz, int | float) and math.isfinite(self.tick_hz) and self.tick_hz > 0):
            raise ValueError(
                f"tick_hz = {self.tick_hz!r} must be a positive rate (100: ODrive's estimate rate)"
            )
        if self.kind == "wheels" and self.left_node == self.right_node:
            raise ValueError(f"left_node and right_node are both {self.left_node}: two wheels need two axes")
        if not (math.isfinite(self.shutdown_margin_s) and self.shutdown_margin_s >= 0):
            raise ValueError(f"shutdown_margin_s = {self.shutdown_margin_s!r} must be >= 0")
        (self.wheels if self.kind == "wheels" else self.joint).validate()

    def shutdown_time_s(self) -> float:
        """The longest a clean shutdown takes: the last command goes stale, the faster wheel's rim brakes
        from its top speed at the stale ramp's deceleration, standstill is held, plus the margin. The
        defaults: 0.1 + min(1.6, 1.5 + 1.2 x 0.25) / 0.4 + 0.3 + 0.2 = 4.6 s. A launcher must give
        drive that long (hilo launch warns at start when grace_s is shorter)."""
        if self.kind != "wheels":
            return 0.0  # the joint's torque goes to zero at once
        lim, g, w = self.wheels.limits, self.wheels.geometry, self.wheels
        rim = min(
            lim.max_wheel_speed_radps * g.wheel_radius_m,
            lim.max_speed_mps + lim.max_yaw_rate_radps * g.track_width_m / 2,
        )
        return (
            lim.stale_after_s + rim / lim.stale_decel_mps2 + w.hold_before_disarm_s + self.shutdown_margin_s
        )


class Drive(Service):
    """Velocity or torque commands from the bus to ODrive axes over CAN."""

    name = "drive"
    config_type = DriveServiceConfig

    def __init__(self, config: DriveServiceConfig, bus):
        super().__init__(config, bus)
        self._lock = threading.Lock()  # commands arrive on Zenoh's thread, ticks on the main thread
        self._stopping = False
        self.status = None
        self._can_seen = (0, 0)  # CAN send errors and bad frames at the last health message
        self._last_odometry: tuple[float, int] = (math.nan, 0)  # (estimates' monotonic time, stamp)

    #: A new estimate's wall-clock stamp under its predecessor's by less than this is the jitter of
    #: reading two clocks, not a clock step: it is stamped as its predecessor.
    STAMP_JITTER_NS = 1_000_000

    def _odometry_stamp(self, taken_monotonic_s: float) -> int:
        """The wall-clock time of the estimates taken at `taken_monotonic_s`. One estimate (republished
        by a tick that heard no newer one) keeps its stamp, and stamps never step back by the jitter of
        reading the two clocks: each time read anew, they went back by ~0.2 us under load and the bus
        dropped that odometry as going backwards. A step back larger than that is the clock's own
        (NTP), which the receivers' backwards check forgets."""
        last_taken, last_ns = self._last_odometry
        if taken_monotonic_s == last_taken:
            return last_ns
        ns = m.now_ns() - max(0, round((time.monotonic() - taken_monotonic_s) * 1e9))
        if 0 < last_ns - ns < self.STAMP_JITTER_NS:
            ns = last_ns
        self._last_odometry = (taken_monotonic_s, ns)
        return ns

    def start(self) -> None:
        c: DriveServiceConfig = self.config
        try:  # before anything is opened: a bad setting stops drive here, saying which
            c.validate()
        except ValueError as e:
            raise BadConfiguration("drive", e) from None
        self.tick_period_s = 1.0 / c.tick_hz
        try:
            self.net = CanSimpleNetwork.open(c.can)
        except CanConfigError as e:
            raise BadConfiguration("drive", e) from None
        if c.kind == "wheels":
            left = self.net.axis(c.left_node, gear_ratio=c.gear_ratio)
            right = self.net.axis(c.right_node, gear_ratio=c.gear_ratio, direction=c.right_direction)
            self.controller = DriveController(left, right, c.wheels)
            self.out = self.bus.publisher(self.key(keys.ODOM), frame_id="odom")
            self._cmd_sub = self.bus.subscribe(self.key(keys.CMD), self.on_cmd)
        else:
            axis = self.net.axis(c.joint_node, gear_ratio=c.gear_ratio)
            self.controller = JointDriveController(axis, c.joint)
            self.out = self.bus.publisher(self.key(keys.JOINT), frame_id="joint")
            self._cmd_sub = self.bus.subscribe(self.key(keys.TORQUE), self.on_torque)
        self.net.start_reader()
        self.controller.start(time.monotonic())

    def on_cmd(self, msg: m.VelocityCommand, key: str) -> None:
        with self._lock:
            if self._stopping:  # shutting down: the ramp to standstill wins over any planner still talking
                return
            if not self.controller.command(msg.v, msg.w, time.monotonic()):
                self.counters.drop("rejected_command", f"v={msg.v} w={msg.w}", key)

    def on_torque(self, msg: m.TorqueCommand, key: str) -> None:
        with self._lock:
            if self._stopping:
                return
            if not self.controller.command(msg.torque, time.monotonic()):
                self.counters.drop("rejected_command", f"torque={msg.torque}", key)

    def tick(self, now: float) -> None:
        with self._lock:
            st = self.controller.tick(now)
        self._publish(st)

    def _publish(self, st) -> None:
        """The status, and the odometry or joint state it holds when its estimates are fresh."""
        self.status = st
        if self.config.kind == "wheels":
            o = st.odometry
            # No odometry from stale estimates: republished, the last pose would read as fresh to the
            # planner, who judges odometry by when it arrives. Silence is what its freshness check
            # sees. The stamp is the estimates' own time (sensing carries each scan by the pose at the
            # scan's stamp: stamped at the tick, the pose trailed the wheels by 5-6 ms, ~4 mm at 0.8 m/s)
            if o is None or not st.estimates_fresh:
                return
            msg = m.Odometry(
                x=o.x_m,
                y=o.y_m,
                theta=o.theta_rad,
                v=o.v_mps,
                w=o.w_radps,
                left_wheel_velocity=st.setpoint.left_radps,
                right_wheel_velocity=st.setpoint.right_radps,
                armed=all(st.armed),
                stale_command=st.setpoint.stale,
            )
            self.out.put(msg, source_stamp_ns=self._odometry_stamp(o.t))
            return
        else:
            # as the wheels' odometry: a stale angle republished stamped now would read as fresh to
            # `hilo assist`, who judges the joint by when its state arrives, and it would assist from a
            # frozen angle
            if st.pos_rad is None or not math.isfinite(st.pos_rad) or not st.estimate_fresh:
                return
            # armed: drive applies its torque. The axis is in closed loop during drive's watchdog
            # self-test too (and until the heartbeat after a fault), while drive sends it nothing:
            # assist took that for armed, explored and told the learner of torques that never acted
            acting = st.armed and st.in_control
            msg = m.JointState(
                theta=st.pos_rad,
                theta_dot=st.vel_radps or 0.0,
                torque=st.setpoint.torque_nm if acting else 0.0,
                armed=acting,
            )
        self.out.put(msg)

    def health_state(self) -> tuple[int, str]:
        st = self.status
        if st is None:
            return m.health_pb2.SERVICE_STATE_STARTING, "not ticked yet"
        net = getattr(self, "net", None)
        can_now = (net.send_error_count, net.bad_frame_count) if net is not None else (0, 0)
        new = (can_now[0] - self._can_seen[0], can_now[1] - self._can_seen[1])
        self._can_seen = can_now
        if self.config.kind == "wheels":
            arm_timeout = self.config.wheels.arm_timeout_s
            return wheels_health(st, new, can_now, arm_timeout)
        return joint_health(st, new, can_now, self.config.joint.arm_timeout_s)

    def stop(self) -> None:
        with self._lock:
            self._stopping = True  # from now on commands are ignored: they go stale and the ramp runs
        # ... and no longer received, so that a planner still talking does not keep Zenoh's callback
        # thread busy into the session's close at exit. A mitigation, not a proven fix: once (1 of 2
        # fresh-clone suites, 0 of 42 reruns) drive did not exit within 9 s of SIGTERM while commands
        # kept coming, cause not found; zenoh-python has had such close-time deadlocks (#434)
        sub = getattr(self, "_cmd_sub", None)
        if sub is not None:
            try:
                sub.undeclare()
            except Exception:  # already gone with its session
                pass
        ctl = getattr(self, "controller", None)
        try:
            if ctl is not None:
                # Keep ticking (and feeding the watchdog) until standstill has been held, then disarm.
                limit = self.config.shutdown_time_s()
                # its odometry goes on while it ramps: a recording shows the wheels come to standstill
                ramped = ramp_to_standstill(
                    ctl,
                    time.monotonic,
                    time.sleep,
                    self.tick_period_s,
                    limit,
                    self._lock,
                    on_status=self._publish,
                )
                if not ramped:
                    log.error(
                        "drive: not at standstill %.1f s after SIGTERM (ticks starved?): disarming", limit
                    )
        except Exception:  # a tick that raised: the axes must not keep their last setpoint
            log.exception("drive: the ramp to standstill failed: disarming at once")
        finally:
            self._disarm_and_close(ctl)

    def _disarm_and_close(self, ctl) -> None:
        try:
            if ctl is not None:
                try:
                    ctl.stop()
                except Exception:
                    log.exception("drive: disarming failed: sending an estop")
                    ctl.estop()
        finally:
            net = getattr(self, "net", None)
            if net is not None:
                net.close()


def ramp_to_standstill(ctl, clock, sleep, period_s: float, limit_s: float, lock=None, on_status=None) -> bool:
    """Tick ``ctl`` (no new commands: they go stale) until it may be disarmed: out of control already,
    or at standstill held for its hold_before_disarm_s (the joint: at once). False when ``limit_s``
    passed first. ``clock`` and ``sleep`` are passed in so that a test runs it in simulated time;
    ``on_status`` gets each tick's status (drive publishes its odometry from it), and its failure
    does not stop the ramp."""
    hold = getattr(getattr(ctl, "config", None), "hold_before_disarm_s", 0.0)
    if not ctl.in_control:  # not armed (waiting, self-testing, refused, halted): a tick could arm it
        return True
    deadline = clock() + limit_s
    lock = lock or contextlib.nullcontext()
    while True:
        with lock:
            st = ctl.tick(clock())
        if on_status is not None:
            try:
                on_status(st)
            except Exception:  # what the ramp reports matters less than the ramp itself
                log.exception("drive: reporting the status while ramping down failed; ramping on silently")
                on_status = None
        if not st.in_control or getattr(st, "held_s", math.inf) >= hold:
            return True
        if clock() >= deadline:
            return False
        sleep(period_s)


_ERROR, _DEGRADED, _OK = (
    m.health_pb2.SERVICE_STATE_ERROR,
    m.health_pb2.SERVICE_STATE_DEGRADED,
    m.health_pb2.SERVICE_STATE_OK,
)
_STARTING = m.health_pb2.SERVICE_STATE_STARTING
_RANK = {_OK: 0, _STARTING: 1, _DEGRADED: 2, _ERROR: 3}


def _worst(issues: list[tuple[int, str]], fallback: str) -> tuple[int, str]:
    if not issues:
        return _OK, fallback
    return max((s for s, _ in issues), key=_RANK.__getitem__), "; ".join(text for _, text in issues)


def _arming_issues(st, arm_timeout_s: float) -> list[tuple[int, str]]:
    if st.phase is Phase.REFUSED:
        return [(_ERROR, st.fault)]
    if st.phase is Phase.FAULT:
        return [(_ERROR, f"{st.fault}: braking to standstill, then disarming")]
    if st.phase is Phase.HALTED:
        return [(_ERROR, f"{st.fault}: halted, axes disarmed (restart drive to arm again)")]
    if st.phase is Phase.SELF_TEST:
        return [(_STARTING, "watchdog self-test: axes armed at zero without feeds, each must disarm itself")]
    if st.phase is Phase.WAITING:
        if st.waited_s > arm_timeout_s:
            return [(_ERROR, f"not armed: no {st.waiting_for} for {st.waited_s:.1f} s")]
        return [(_STARTING, f"waiting for {st.waiting_for or 'the axes'} before arming")]
    if st.phase is Phase.STOPPED:
        return [(_DEGRADED, "stopped: axes disarmed")]
    armed = all(st.armed) if isinstance(st.armed, tuple) else st.armed
    return [] if armed else [(_DEGRADED, "axes not armed yet")]


def _can_issues(new: tuple[int, int], total: tuple[int, int]) -> list[tuple[int, str]]:
    out = []
    if new[0]:
        out.append((_DEGRADED, f"CAN: {new[0]} sends failed since the last health ({total[0]} in all)"))
    if new[1]:
        out.append((_DEGRADED, f"CAN: {new[1]} bad frames since the last health ({total[1]} in all)"))
    return out


def wheels_health(
    st: DriveStatus, can_new: tuple[int, int], can_total: tuple[int, int], arm_timeout_s: float
) -> tuple[int, str]:
    """The wheels' health, worst first: ERROR for a fault (an axis lost or faulted in control, a latched
    fault refusing arming, no axis heard for arm_timeout_s), DEGRADED for stale encoder estimates (no
    odometry goes out) and CAN sends failing or bad frames since the last health message."""
    issues = _arming_issues(st, arm_timeout_s)
    if st.in_control and not st.estimates_fresh:
        ages = ", ".join(
            f"{side} {age:.2f} s" for side, age in zip(("left", "right"), st.estimate_age_s, strict=True)
        )
        issues.append((_DEGRADED, f"encoder estimates stale ({ages} old): no odometry published"))
    issues += _can_issues(can_new, can_total)
    return _worst(issues, "stale command: ramp/hold" if st.setpoint.stale else "in control")


def joint_health(
    st: JointStatus, can_new: tuple[int, int], can_total: tuple[int, int], arm_timeout_s: float
) -> tuple[int, str]:
    issues = _arming_issues(st, arm_timeout_s)
    if st.in_control and not st.estimate_fresh:
        age = "none yet" if math.isinf(st.estimate_age_s) else f"{st.estimate_age_s:.2f} s old"
        issues.append((_DEGRADED, f"encoder estimate stale ({age}): no joint state published"))
    if not issues:
        # the joint's range-of-motion stops at work
        if st.setpoint.angle_unknown:
            issues.append((_DEGRADED, "no fresh joint angle: no torque (end stops set)"))
        elif st.setpoint.end_stop:
            issues.append((_OK, "end stop: outward torque cut"))
    issues += _can_issues(can_new, can_total)
    return _worst(issues, "stale command: zero torque" if st.setpoint.stale else "in control")


def main(argv: list[str] | None = None) -> int:
    return run(Drive, argv)


if __name__ == "__main__":
    sys.exit(main())
