"""An ODrive axis emulator that answers CANSimple frames as the firmware does.

Per axis (one CANSimple node):

- axis state IDLE or CLOSED_LOOP_CONTROL (Set_Axis_State); closed loop is refused while an error
  is latched, as the firmware does; Clear_Errors clears them.
- control modes VELOCITY_CONTROL (a PI velocity loop, as ODrive's, producing a torque) and
  TORQUE_CONTROL (torque setpoint, with ODrive's torque-mode velocity limiter), set by
  Set_Controller_Mode, driven by Set_Input_Vel / Set_Input_Torque.
- a rigid-body load: ``J dw/dt = tau_motor - b w + tau_ext`` with the motor torque clipped to the
  torque limit (current limit x torque constant), so velocity never jumps and acceleration is at
  most ``tau_max / J``. In IDLE the motor gives no torque and the wheel coasts.
- the watchdog, enabled with a timeout (ODrive: ``axis.config.enable_watchdog`` and
  ``axis.config.watchdog_timeout``, disabled / 0 s by default, so hilo's deployment config sets
  it; 0.5 s here). In the open ODrive firmware (0.5.x, ``CANSimple::do_command``) every CANSimple
  frame addressed to the axis feeds it; ``watchdog_feed="setpoint"`` narrows that to Set_Input_*
  frames for a stricter check. It runs in closed loop (entering closed loop feeds it); on expiry the
  axis latches WATCHDOG_TIMER_EXPIRED (also its disarm reason) and goes IDLE.
- Estop latches ESTOP_REQUESTED and goes IDLE.
- ``external_dynamics``: a simulator with its own physics reads ``torque_nm`` (the motor torque,
  limits applied) and writes the encoder state back with ``set_state`` (``hilo sim joint``).
- cyclic Heartbeat (ODrive default 100 ms) and Get_Encoder_Estimates (ODrive default 10 ms), both
  configurable; RTR requests for Get_Encoder_Estimates, Get_Error, Get_Torques and Heartbeat are
  answered.

:class:`ODriveAxisEmulator` and :class:`ODriveEmulator` (several axes, one bus) are pure logic
stepped with simulated time (``receive(frame, t)``, ``step(t)`` return the frames to send).
:class:`EmulatorRunner` runs an ODriveEmulator in real time on a python-can bus in a thread, and
``main`` runs one as a process (``python -m hilo.canbus.odrive_emulator``).
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can

from hilo.canbus import cansimple as cs
from hilo.canbus.interfaces import BUS_ERRORS, DEFAULT_REMOTE_PORT, CanConfig, open_bus

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi
SETPOINT_CMDS = (cs.Cmd.SET_INPUT_VEL, cs.Cmd.SET_INPUT_TORQUE, cs.Cmd.SET_INPUT_POS)


@dataclass
class ODriveAxisConfig:
    node_id: int = 0
    # watchdog on with 0.5 s: ODrive ships it off (timeout 0); hilo's deployment enables it
    watchdog_enabled: bool = True
    watchdog_timeout_s: float = 0.5
    # "any": every frame to the node feeds it (open ODrive firmware 0.5.x); "setpoint": Set_Input_* only
    watchdog_feed: str = "any"
    heartbeat_period_s: float = 0.1  # ODrive default heartbeat_rate_ms = 100
    encoder_period_s: float = 0.01  # ODrive default encoder_rate_ms = 10
    # 30 kg rollator on two 0.1 m wheels: 15 kg x (0.1 m)^2 per wheel, plus the hub motor's rotor
    inertia_kgm2: float = 0.16
    viscous_nm_per_radps: float = 0.05  # rolling and bearing losses, small
    torque_constant_nm_per_a: float = 0.5  # a rollator-size hub motor
    current_limit_a: float = 20.0  # -> 10 N m torque limit
    vel_limit_revps: float = 4.0  # ~2.5 m/s at r=0.1 m: well above drive's own limit, a last guard
    # velocity loop: ~50 ms time constant with the inertia above (J / (kv / 2 pi))
    vel_gain_nm_per_revps: float = 20.0
    # ODrive's default ratio vel_integrator_gain / vel_gain = (1/3) / (1/6) = 2 per second
    vel_integrator_gain_nm_per_rev: float = 40.0
    substep_s: float = 0.001  # physics step; the time constants are >= 50 ms
    # True: a simulator owns the load's motion (e.g. the assisted arm with its subject): the axis
    # still computes and reports the motor torque, but its own rigid-body model stays still and the
    # simulator writes the encoder state with set_state(); False: the built-in load above moves it
    external_dynamics: bool = False
    # False: the motor was never calibrated: a closed-loop request leaves the axis idle with
    # Procedure_Result NOT_CALIBRATED, as the firmware does (the likeliest fault of a new install)
    calibrated: bool = True

    def validate(self) -> None:
        cs.arbitration_id(self.node_id, 0)
        if self.watchdog_feed not in ("any", "setpoint"):
            raise ValueError(f"watchdog_feed must be 'any' or 'setpoint', not {self.watchdog_feed!r}")
        for name in ("watchdog_timeout_s", "inertia_kgm2", "substep_s", "torque_constant_nm_per_a"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")


class ODriveAxisEmulator:
    """One axis, stepped with simulated (or monotonic) time in seconds."""

    def __init__(self, config: ODriveAxisConfig, t0: float = 0.0) -> None:
        config.validate()
        self.config = config
        self.node_id = config.node_id
        self.t = t0
        self.state = cs.AxisState.IDLE
        self.error = cs.AxisError.NONE
        self.disarm_reason = cs.AxisError.NONE
        self.procedure_result = cs.ProcedureResult.SUCCESS
        self.control_mode = cs.ControlMode.VELOCITY_CONTROL
        self.input_mode = cs.InputMode.PASSTHROUGH
        self.input_vel_revps = 0.0
        self.input_torque_nm = 0.0
        self.torque_ff_nm = 0.0
        self.vel_limit_revps = config.vel_limit_revps
        self.current_limit_a = config.current_limit_a
        self.pos_rad = 0.0
        self.vel_radps = 0.0
        self.torque_nm = 0.0  # motor torque last applied
        self.external_torque_nm = 0.0  # load torque set by a simulator
        self._integrator_nm = 0.0
        self._watchdog_fed_t = t0
        self._next_heartbeat = t0
        self._next_encoder = t0
        self.watchdog_expired_at: float | None = None
        self.received_count = 0

    # -- state --
    @property
    def armed(self) -> bool:
        return self.state == cs.AxisState.CLOSED_LOOP_CONTROL

    @property
    def torque_limit_nm(self) -> float:
        return self.current_limit_a * self.config.torque_constant_nm_per_a

    def _disarm(self, error: cs.AxisError) -> None:
        self.error |= error
        self.disarm_reason = error
        self.state = cs.AxisState.IDLE
        self._integrator_nm = 0.0

    def _enter_closed_loop(self, t: float) -> None:
        if self.error:  # firmware refuses to arm with a latched error
            return
        if not self.config.calibrated:
            self.procedure_result = cs.ProcedureResult.NOT_CALIBRATED
            return
        self.procedure_result = cs.ProcedureResult.SUCCESS
        self.state = cs.AxisState.CLOSED_LOOP_CONTROL
        self._integrator_nm = 0.0
        self._watchdog_fed_t = t

    # -- frames in --
    def receive(self, frame: cs.Frame, t: float) -> list[cs.Frame]:
        """Handle one frame addressed to this node at time t (the physics is not advanced: call
        step for that); returns the frames to answer with."""
        self.received_count += 1
        if frame.cmd in SETPOINT_CMDS or self.config.watchdog_feed == "any":
            self._watchdog_fed_t = t
        try:
            msg = cs.decode(frame)
        except cs.CanSimpleError:
            return []
        out: list[cs.Message] = []
        if isinstance(msg, cs.Request):
            if msg.cmd == cs.Cmd.GET_ENCODER_ESTIMATES:
                out.append(self._encoder_msg())
            elif msg.cmd == cs.Cmd.HEARTBEAT:
                out.append(self._heartbeat_msg())
            elif msg.cmd == cs.Cmd.GET_ERROR:
                out.append(cs.ErrorStatus(self.node_id, int(self.error), int(self.disarm_reason)))
            elif msg.cmd == cs.Cmd.GET_TORQUES:
                target = self.input_torque_nm if self.control_mode == cs.ControlMode.TORQUE_CONTROL else 0.0
                out.append(cs.Torques(self.node_id, target, self.torque_nm))
        elif isinstance(msg, cs.SetInputVel):
            if math.isfinite(msg.vel_revps) and math.isfinite(msg.torque_ff_nm):
                self.input_vel_revps = msg.vel_revps
                self.torque_ff_nm = msg.torque_ff_nm
        elif isinstance(msg, cs.SetInputTorque):
            if math.isfinite(msg.torque_nm):
                self.input_torque_nm = msg.torque_nm
        elif isinstance(msg, cs.SetControllerMode):
            if msg.control_mode in (cs.ControlMode.VELOCITY_CONTROL, cs.ControlMode.TORQUE_CONTROL):
                self.control_mode = cs.ControlMode(msg.control_mode)
                self._integrator_nm = 0.0
            self.input_mode = msg.input_mode
        elif isinstance(msg, cs.SetAxisState):
            if msg.state == cs.AxisState.CLOSED_LOOP_CONTROL:
                self._enter_closed_loop(t)
            elif msg.state == cs.AxisState.IDLE:
                self.state = cs.AxisState.IDLE
                self._integrator_nm = 0.0
        elif isinstance(msg, cs.SetLimits):
            if math.isfinite(msg.velocity_limit_revps) and msg.velocity_limit_revps >= 0:
                self.vel_limit_revps = msg.velocity_limit_revps
            if math.isfinite(msg.current_limit_a) and msg.current_limit_a >= 0:
                self.current_limit_a = msg.current_limit_a
        elif isinstance(msg, cs.Estop):
            self._disarm(cs.AxisError.ESTOP_REQUESTED)
        elif isinstance(msg, cs.ClearErrors):
            self.error = cs.AxisError.NONE
            self.disarm_reason = cs.AxisError.NONE
        return [cs.encode(m) for m in out]

    # -- time --
    def _motor_torque(self) -> float:
        if not self.armed:
            return 0.0
        tau_max = self.torque_limit_nm
        vel_revps = self.vel_radps / TWO_PI
        kv = self.config.vel_gain_nm_per_revps
        vlim = self.vel_limit_revps
        if self.control_mode == cs.ControlMode.VELOCITY_CONTROL:
            setpoint = max(-vlim, min(vlim, self.input_vel_revps))
            err = setpoint - vel_revps
            self._integrator_nm += self.config.vel_integrator_gain_nm_per_rev * err * self.config.substep_s
            self._integrator_nm = max(-tau_max, min(tau_max, self._integrator_nm))  # anti-windup
            tau = kv * err + self._integrator_nm + self.torque_ff_nm
        else:
            tau = self.input_torque_nm
            # ODrive's torque-mode velocity limiter: torque fades to stop at +-vel_limit
            tau = max(kv * (-vlim - vel_revps), min(kv * (vlim - vel_revps), tau))
        return max(-tau_max, min(tau_max, tau))

    def set_state(self, pos_rad: float, vel_radps: float) -> None:
        """The encoder's position and velocity, written by a simulator that owns the load's motion
        (``external_dynamics``); the next Get_Encoder_Estimates reports them."""
        self.pos_rad = float(pos_rad)
        self.vel_radps = float(vel_radps)

    def _advance(self, dt: float) -> None:
        tau = self._motor_torque()
        self.torque_nm = tau
        if self.config.external_dynamics:
            return
        acc = (tau - self.config.viscous_nm_per_radps * self.vel_radps + self.external_torque_nm) / (
            self.config.inertia_kgm2
        )
        new_vel = self.vel_radps + acc * dt
        if not self.armed and self.external_torque_nm == 0.0 and new_vel * self.vel_radps < 0:
            new_vel = 0.0  # friction does not reverse a coasting wheel
        self.pos_rad += 0.5 * (self.vel_radps + new_vel) * dt
        self.vel_radps = new_vel

    def _check_watchdog(self) -> None:
        cfg = self.config
        if cfg.watchdog_enabled and self.armed and self.t - self._watchdog_fed_t > cfg.watchdog_timeout_s:
            self.watchdog_expired_at = self.t
            log.info("node %d: watchdog expired at t=%.3f, disarming", self.node_id, self.t)
            self._disarm(cs.AxisError.WATCHDOG_TIMER_EXPIRED)

    def _heartbeat_msg(self) -> cs.Heartbeat:
        return cs.Heartbeat(self.node_id, int(self.error), int(self.state), int(self.procedure_result), False)

    def _encoder_msg(self) -> cs.EncoderEstimates:
        return cs.EncoderEstimates(self.node_id, self.pos_rad / TWO_PI, self.vel_radps / TWO_PI)

    def step(self, t: float) -> list[cs.Frame]:
        """Advance to time t; returns the cyclic frames due (at most one of each per call)."""
        h = self.config.substep_s
        while self.t < t - 1e-12:
            dt = min(h, t - self.t)
            self._advance(dt)
            self.t += dt
            self._check_watchdog()
        out: list[cs.Message] = []
        cfg = self.config
        if cfg.heartbeat_period_s > 0 and self.t >= self._next_heartbeat - 1e-9:
            out.append(self._heartbeat_msg())
            self._next_heartbeat = max(self._next_heartbeat + cfg.heartbeat_period_s, self.t)
        if cfg.encoder_period_s > 0 and self.t >= self._next_encoder - 1e-9:
            out.append(self._encoder_msg())
            self._next_encoder = max(self._next_encoder + cfg.encoder_period_s, self.t)
        return [cs.encode(m) for m in out]


class ODriveEmulator:
    """Several emulated axes (e.g. the two wheel axes) sharing one CAN bus."""

    def __init__(self, axes: Sequence[ODriveAxisConfig], t0: float = 0.0) -> None:
        self.axes = {c.node_id: ODriveAxisEmulator(c, t0) for c in axes}
        if len(self.axes) != len(axes):
            raise ValueError("node ids must be distinct")

    def axis(self, node_id: int) -> ODriveAxisEmulator:
        return self.axes[node_id]

    def receive(self, frame: cs.Frame, t: float) -> list[cs.Frame]:
        ax = self.axes.get(frame.node_id)
        return ax.receive(frame, t) if ax is not None else []

    def step(self, t: float) -> list[cs.Frame]:
        out: list[cs.Frame] = []
        for ax in self.axes.values():
            out.extend(ax.step(t))
        return out


class EmulatorRunner:
    """Runs an :class:`ODriveEmulator` in real time on a python-can bus, in a daemon thread.

    It waits for frames at most until the next physics tick (``period_s``), answers them, steps
    the emulator to the clock and sends what is due. ``lock`` guards the emulator for a simulator
    that reads or sets its state (e.g. ``external_torque_nm``) from another thread.
    """

    def __init__(
        self,
        emulator: ODriveEmulator,
        bus: can.BusABC,
        period_s: float = 0.002,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.emulator = emulator
        self.bus = bus
        self.period_s = period_s
        self.clock = clock
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sent_count = 0
        self.send_error_count = 0
        self._recv_errors = 0

    def _send(self, frames: list[cs.Frame]) -> None:
        for f in frames:
            try:
                self.bus.send(cs.to_can_message(f))
                self.sent_count += 1
            except BUS_ERRORS as e:
                if self.send_error_count == 0:
                    log.warning("emulator CAN send failed: %s", e)
                self.send_error_count += 1

    def run(self, duration_s: float | None = None) -> None:
        """Run in the calling thread until stop() (or for duration_s)."""
        t_start = self.clock()
        with self.lock:
            for ax in self.emulator.axes.values():  # time starts now
                ax.t = t_start
                ax._watchdog_fed_t = ax._next_heartbeat = ax._next_encoder = t_start
        next_tick = t_start
        while not self._stop.is_set():
            now = self.clock()
            if duration_s is not None and now - t_start >= duration_s:
                break
            out: list[cs.Frame] = []
            try:
                msg = self.bus.recv(max(0.0, next_tick - now))
            except BUS_ERRORS as e:  # the bus went away: keep the physics running, retry
                self._recv_errors += 1
                if self._recv_errors == 1:
                    log.warning("emulator CAN receive failed: %s", e)
                msg = None
                time.sleep(0.01)
            with self.lock:
                while msg is not None:
                    frame = cs.from_can_message(msg)
                    if frame is not None:
                        out.extend(self.emulator.receive(frame, self.clock()))
                    try:
                        msg = self.bus.recv(0.0)
                    except BUS_ERRORS:
                        msg = None
                now = self.clock()
                if now >= next_tick:
                    out.extend(self.emulator.step(now))
                    next_tick = max(next_tick + self.period_s, now)
            self._send(out)

    def start(self) -> EmulatorRunner:
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="odrive-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def __enter__(self) -> EmulatorRunner:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    """``hilo sim odrive``: emulated ODrive axes on a CAN bus, in real time."""
    ap = argparse.ArgumentParser(prog="hilo sim odrive", description="Emulated ODrive axes on a CAN bus")
    ap.add_argument("--interface", default="remote", choices=("virtual", "remote", "socketcan"))
    ap.add_argument("--channel", default="hilo")
    ap.add_argument("--port", type=int, default=DEFAULT_REMOTE_PORT, help="remote server port (127.0.0.1)")
    ap.add_argument("--nodes", default="0,1", help="comma-separated CANSimple node ids")
    ap.add_argument("--watchdog-timeout", type=float, default=0.5, help="seconds; 0 disables the watchdog")
    ap.add_argument("--encoder-period", type=float, default=0.01)
    ap.add_argument("--heartbeat-period", type=float, default=0.1)
    ap.add_argument("--duration", type=float, default=None, help="seconds to run (default: until killed)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    nodes = [int(n) for n in args.nodes.split(",") if n.strip()]
    axes = [
        ODriveAxisConfig(
            node_id=n,
            watchdog_enabled=args.watchdog_timeout > 0,
            watchdog_timeout_s=args.watchdog_timeout if args.watchdog_timeout > 0 else 0.5,
            encoder_period_s=args.encoder_period,
            heartbeat_period_s=args.heartbeat_period,
        )
        for n in nodes
    ]
    bus = open_bus(CanConfig(interface=args.interface, channel=args.channel, port=args.port))
    runner = EmulatorRunner(ODriveEmulator(axes), bus)
    from hilo.core.signals import on_stop_signals

    # SIGTERM as Ctrl-C: the bus shut down, exit 0 (installed before READY, which a caller may answer
    # with a signal at once)
    on_stop_signals(lambda _name: runner.stop())
    print(f"READY nodes={','.join(map(str, nodes))}", flush=True)
    try:
        runner.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
