"""`hilo drive`: the only process that commands motors. One instance per robot: `kind = "wheels"`
takes velocity commands on `cmd` and publishes `odom`; `kind = "joint"` takes `torque` and
publishes `joint`. The limits are enforced here, last, whatever arrives; stale commands ramp the
wheels to standstill within the deceleration limit (or set the joint torque to zero) and hold, and
the ODrive watchdog is fed for as long as this process runs and is in control. The joint can have
range-of-motion end stops (`joint.limits`, hilo.algorithms.drive_control.TorqueLimits): past them no
torque pushes further out."""

from __future__ import annotations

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
from hilo.core.service import Service, ServiceConfig, run
from hilo.drive.controller import DriveConfig, DriveController, JointDriveConfig, JointDriveController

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
    #: On SIGTERM, ramp to standstill (never stop dead in front of the user) for at most this long:
    #: from the planner's top speed, 1.2 m/s at the stale ramp's 0.4 m/s^2, takes 3.0 s (measured in
    #: `make demo`: 3.09 s, turning). A launcher must give drive that long (deploy/sim.toml: grace_s).
    shutdown_ramp_s: float = 3.4


class Drive(Service):
    """Velocity or torque commands from the bus to ODrive axes over CAN."""

    name = "drive"
    config_type = DriveServiceConfig

    def __init__(self, config: DriveServiceConfig, bus):
        super().__init__(config, bus)
        if config.kind not in ("wheels", "joint"):
            raise ValueError(f"kind must be wheels or joint, got {config.kind!r}")
        self.tick_period_s = 1.0 / config.tick_hz
        self._lock = threading.Lock()  # commands arrive on Zenoh's thread, ticks on the main thread
        self._stopping = False
        self.status = None

    def start(self) -> None:
        c: DriveServiceConfig = self.config
        try:
            self.net = CanSimpleNetwork.open(c.can)
        except CanConfigError as e:
            raise SystemExit(f"hilo drive: {e}") from None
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
        self.status = st
        if self.config.kind == "wheels":
            o = st.odometry
            if o is None:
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
        else:
            if st.pos_rad is None or not math.isfinite(st.pos_rad):
                return
            msg = m.JointState(
                theta=st.pos_rad, theta_dot=st.vel_radps or 0.0, torque=st.setpoint.torque_nm, armed=st.armed
            )
        self.out.put(msg)

    def health_state(self) -> tuple[int, str]:
        st = self.status
        if st is None:
            return m.health_pb2.SERVICE_STATE_STARTING, "not ticked yet"
        armed = all(st.armed) if isinstance(st.armed, tuple) else st.armed
        if not armed:
            return m.health_pb2.SERVICE_STATE_DEGRADED, "axes not armed"
        stale = st.setpoint.stale
        # the joint's range-of-motion stops at work (the wheels' setpoint has no such fields)
        if getattr(st.setpoint, "angle_unknown", False):
            return m.health_pb2.SERVICE_STATE_DEGRADED, "no fresh joint angle: no torque (end stops set)"
        if getattr(st.setpoint, "end_stop", False):
            return m.health_pb2.SERVICE_STATE_OK, "end stop: outward torque cut"
        return m.health_pb2.SERVICE_STATE_OK, "stale command: ramp/hold" if stale else "in control"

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
        if ctl is not None:
            # Keep ticking (and feeding the watchdog) until standstill, then disarm.
            deadline = time.monotonic() + self.config.shutdown_ramp_s
            while time.monotonic() < deadline:
                with self._lock:
                    st = ctl.tick(time.monotonic())
                if getattr(st.setpoint, "holding", True):
                    break
                time.sleep(self.tick_period_s)
            ctl.stop()
        net = getattr(self, "net", None)
        if net is not None:
            net.close()


def main(argv: list[str] | None = None) -> int:
    return run(Drive, argv)


if __name__ == "__main__":
    sys.exit(main())
