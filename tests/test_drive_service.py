"""`hilo drive` as a service object: its configuration checks, its shutdown ramp (simulated time, the
ODrive emulator on a virtual CAN bus), and, in real time against the emulator on a virtual bus, the
odometry it publishes only from fresh encoder estimates and the health it reports."""

from __future__ import annotations

import contextlib
import itertools
import threading
import time

import can
import pytest
from support import StandInBus
from test_drive_control_can import SimRig

from hilo.canbus import cansimple as cs
from hilo.canbus.interfaces import CanConfig
from hilo.canbus.odrive_emulator import EmulatorRunner, ODriveAxisConfig, ODriveEmulator
from hilo.core import keys
from hilo.core import messages as m
from hilo.drive.service import Drive, DriveServiceConfig, ramp_to_standstill

_chan = itertools.count()


@pytest.mark.parametrize(
    ("setting", "match"),
    [
        ({"tick_hz": 0.0}, "tick_hz"),
        ({"tick_hz": -100.0}, "tick_hz"),
        ({"tick_hz": float("nan")}, "tick_hz"),
        ({"left_node": 3, "right_node": 3}, "left_node and right_node are both 3"),
    ],
)
def test_a_configuration_drive_cannot_run_is_refused_at_start_saying_which(setting, match):
    """Before: tick_hz 0 raised ZeroDivisionError; equal nodes made both wheels one axis, silently."""
    cfg = DriveServiceConfig(
        can=CanConfig(interface="virtual", channel=f"t_drive_cfg_{next(_chan)}"), **setting
    )
    svc = Drive(cfg, StandInBus("drive"))
    with pytest.raises(SystemExit, match=f"bad configuration: .*{match}") as refused:
        svc.start()
    assert refused.value.code == 2  # a usage error: hilo launch does not restart it
    assert not hasattr(svc, "net")  # refused before any CAN bus was opened
    # the joint's drive has one node: its wheel nodes are not its business
    DriveServiceConfig(kind="joint", left_node=3, right_node=3).validate()


def test_the_shutdown_time_follows_the_limits():
    cfg = DriveServiceConfig()
    # 0.1 s to go stale, 1.6 m/s at the rim (the wheel speed limit binds before 1.5 + 1.2 x 0.25) at
    # 0.4 m/s^2, the 0.3 s hold, the 0.2 s margin
    assert cfg.shutdown_time_s() == pytest.approx(0.1 + 1.6 / 0.4 + 0.3 + 0.2)
    slow = DriveServiceConfig()
    slow.wheels.limits.stale_decel_mps2 = 0.2
    assert slow.shutdown_time_s() == pytest.approx(0.1 + 1.6 / 0.2 + 0.3 + 0.2)
    assert DriveServiceConfig(kind="joint").shutdown_time_s() == 0.0


def test_shutdown_from_the_top_speed_holds_standstill_before_it_disarms():
    """SIGTERM with the wheels at the limits' top (1.6 m/s at the outer rim, a turn at 1.5 m/s): the
    ramp runs to standstill, holds, and only then disarms, within shutdown_time_s. With the former
    fixed 3.4 s (sized for 1.2 m/s) drive disarmed mid-ramp, the wheels still at 0.25 and 0.29 m/s."""
    cfg = DriveServiceConfig()
    r = SimRig(drive_cfg=cfg.wheels)
    try:
        r.advance(0.2)
        r.ctl.start(r.t)
        r.advance(4.0, on_tick=lambda t: r.ctl.command(1.5, 0.4, t))
        assert max(r.wheel_speeds_mps()) == pytest.approx(1.6, abs=0.01)
        t0 = r.t
        truth = []

        def sleep(dt):
            r.advance(round(r.t + dt, 9), tick_every=None)
            truth.append(r.wheel_speeds_mps())

        assert ramp_to_standstill(r.ctl, lambda: r.t, sleep, 0.01, cfg.shutdown_time_s())
        took = r.t - t0
        r.ctl.stop()
        r.pump()
        assert 0.1 + 1.6 / 0.4 + 0.3 <= took + 0.011 and took <= cfg.shutdown_time_s()
        at_disarm = r.wheel_speeds_mps()
        assert max(abs(v) for v in at_disarm) < 0.02  # the velocity loop's small undershoot, no more
        idle = [t for t, f in r.drive_frames(cs.Cmd.SET_AXIS_STATE, after=t0) if f.state == cs.AxisState.IDLE]
        assert len(idle) == 2 and not any(ax.armed for ax in r.emu.axes.values())
        lim = cfg.wheels.limits
        for side in (0, 1):
            s = [v[side] for v in truth]
            assert max((a - b) / 0.01 for a, b in itertools.pairwise(s)) <= lim.max_decel_mps2
    finally:
        r.close()


class _LiveDrive:
    """Drive as a service object on a virtual CAN bus, the emulator running in real time on it, ticked
    here at 100 Hz in real time (bounded)."""

    def __init__(self):
        ch = f"t_drive_svc_{next(_chan)}"
        self.emu = ODriveEmulator([ODriveAxisConfig(node_id=0), ODriveAxisConfig(node_id=1)])
        self.emu_bus = can.Bus(interface="virtual", channel=ch)
        self.runner = EmulatorRunner(self.emu, self.emu_bus).start()
        self.bus = StandInBus("drive")
        self.svc = Drive(DriveServiceConfig(can=CanConfig(interface="virtual", channel=ch)), self.bus)
        self.svc.start()
        self.cmd_key = next(iter(self.bus.subs))
        self.published: list[tuple[float, int]] = []  # (t, odometry messages out so far)

    def run(self, seconds: float, v: float = 0.3) -> None:
        t_end = time.monotonic() + seconds
        next_t = time.monotonic()
        while time.monotonic() < t_end:
            self.bus.subs[self.cmd_key](m.VelocityCommand(v=v, w=0.0), self.cmd_key)
            self.svc.tick(time.monotonic())
            self.published.append((time.monotonic(), len(self.bus.sent(keys.ODOM))))
            next_t += 0.01
            time.sleep(max(0.0, next_t - time.monotonic()))

    def arm(self, timeout_s: float = 5.0) -> None:
        """Run until drive has armed both axes (its watchdog self-test first: ~0.6 s), bounded."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            self.run(0.05)
            st = self.svc.status
            if st is not None and st.in_control and st.armed == (True, True):
                return
        raise AssertionError(f"drive did not arm within {timeout_s} s: {self.svc.status}")

    def close(self) -> None:
        try:
            self.svc.stop()  # the shutdown ramp, from 0.3 m/s: about 1.2 s
        finally:
            self.runner.stop()
            self.emu_bus.shutdown()


def test_no_odometry_from_stale_encoder_estimates_and_health_says_why():
    """The right axis' encoder estimates stop (its heartbeats go on): drive stops publishing odometry
    once they are older than estimate_timeout_s, and health says DEGRADED, naming them. Before, the
    last odometry went out at 100 Hz stamped now, so sensing took it for fresh. A bad frame on the bus
    shows in health too."""
    live = _LiveDrive()
    try:
        live.arm()
        live.run(1.5)
        assert live.svc.status.armed == (True, True)
        assert live.published[-1][1] > 50
        assert live.svc.health_state() == (m.health_pb2.SERVICE_STATE_OK, "in control")
        with live.runner.lock:
            live.emu.axis(1).config.encoder_period_s = 0.0
        t_stop = time.monotonic()
        live.run(0.8)
        n_then = next(
            n for t, n in live.published if t > t_stop + 0.15
        )  # 50 ms timeout, slack for a busy machine
        assert live.published[-1][1] == n_then  # nothing since
        state, detail = live.svc.health_state()
        assert state == m.health_pb2.SERVICE_STATE_DEGRADED
        assert "encoder estimates stale" in detail and "no odometry published" in detail and "right" in detail
        # a heartbeat frame of the wrong length (a bad frame) from node 0
        live.emu_bus.send(
            can.Message(arbitration_id=(0 << 5) | cs.Cmd.HEARTBEAT, data=b"\x01", is_extended_id=False)
        )
        with live.runner.lock:
            live.emu.axis(1).config.encoder_period_s = 0.01
        live.run(0.3)
        state, detail = live.svc.health_state()
        assert state == m.health_pb2.SERVICE_STATE_DEGRADED and "CAN: 1 bad frames" in detail, detail
        assert live.svc.health_state() == (m.health_pb2.SERVICE_STATE_OK, "in control")  # once per window
        assert live.published[-1][1] > n_then  # odometry back with the estimates
    finally:
        live.close()


@contextlib.contextmanager
def _joint_drive():
    """The joint's drive as a service object on a virtual CAN bus, an emulated axis (node 2) running in
    real time on it: (service, its stand-in bus, the emulator, its runner); stopped after."""
    ch = f"t_drive_svc_{next(_chan)}"
    emu = ODriveEmulator([ODriveAxisConfig(node_id=2)])
    emu_bus = can.Bus(interface="virtual", channel=ch)
    runner = EmulatorRunner(emu, emu_bus).start()
    bus = StandInBus("drive")
    svc = Drive(DriveServiceConfig(kind="joint", can=CanConfig(interface="virtual", channel=ch)), bus)
    svc.start()
    try:
        yield svc, bus, emu, runner
    finally:
        try:
            svc.stop()
        finally:
            runner.stop()
            emu_bus.shutdown()


def test_no_joint_state_from_a_stale_encoder_estimate_and_health_says_why():
    """The joint's drive: its encoder estimates stop (the heartbeats go on). The last angle republished
    stamped now would read as fresh to `hilo assist`, which judges the joint by when its state
    arrives, and it would assist from a frozen angle: no JointState goes out once the estimate is older
    than angle_stale_s, health says DEGRADED, and both come back with the estimates."""
    with _joint_drive() as (svc, bus, emu, runner):
        key = next(iter(bus.subs))
        sent: list[tuple[float, int]] = []

        def run(seconds: float) -> None:
            t_end = next_t = time.monotonic()
            t_end += seconds
            while time.monotonic() < t_end:
                bus.subs[key](m.TorqueCommand(torque=0.2), key)
                svc.tick(time.monotonic())
                sent.append((time.monotonic(), len(bus.sent(keys.JOINT))))
                next_t += 0.01
                time.sleep(max(0.0, next_t - time.monotonic()))

        run(1.0)
        assert svc.status.armed and sent[-1][1] > 30
        assert svc.health_state() == (m.health_pb2.SERVICE_STATE_OK, "in control")
        with runner.lock:
            emu.axis(2).config.encoder_period_s = 0.0
        t_stop = time.monotonic()
        run(0.6)
        n_then = next(n for t, n in sent if t > t_stop + 0.15)  # 50 ms age bound, slack for a busy machine
        assert sent[-1][1] == n_then  # nothing since
        state, detail = svc.health_state()
        assert state == m.health_pb2.SERVICE_STATE_DEGRADED and "encoder estimate stale" in detail, detail
        with runner.lock:
            emu.axis(2).config.encoder_period_s = 0.01
        run(0.3)
        assert sent[-1][1] > n_then and svc.health_state() == (m.health_pb2.SERVICE_STATE_OK, "in control")


def test_the_joint_reads_unarmed_until_drive_is_in_control():
    """The joint's drive starts with its watchdog self-test (~0.6 s): the axis is in closed loop, at zero
    torque, and drive sends it nothing. Every JointState of that time says armed=False and torque 0, so
    that `hilo assist` neither explores nor records transitions of a torque that never acted (it read
    armed=True from the heartbeat, with the commanded 0.2 N m); once drive is in control, armed=True."""
    with _joint_drive() as (svc, bus, _emu, _runner):
        key = next(iter(bus.subs))
        seen = []  # (drive in control, the axis armed by its heartbeat, the JointState's armed and torque)
        t_end = next_t = time.monotonic()
        t_end += 1.5
        while time.monotonic() < t_end:
            bus.subs[key](m.TorqueCommand(torque=0.2), key)
            n = len(bus.sent(keys.JOINT))
            svc.tick(time.monotonic())
            for js in bus.sent(keys.JOINT)[n:]:
                seen.append((svc.status.in_control, svc.status.armed, js.armed, js.torque))
            next_t += 0.01
            time.sleep(max(0.0, next_t - time.monotonic()))
        self_test = [s for s in seen if not s[0] and s[1]]
        assert len(self_test) >= 10, "no JointState while the axis was armed for the self-test"
        assert all(not armed and torque == 0.0 for _, _, armed, torque in self_test)
        assert seen[-1][0] and seen[-1][2] and seen[-1][3] == pytest.approx(0.2)


def test_odometry_goes_on_while_drive_ramps_down_on_stop():
    """SIGTERM: drive ramps the wheels to standstill, and publishes its odometry all the way, so that a
    recording shows the ramp (it used to fall silent at the stop, the wheels still at speed)."""
    live = _LiveDrive()
    try:
        live.arm()
        live.run(1.0, v=0.3)
        n_before = len(live.bus.sent(keys.ODOM))
        assert live.bus.sent(keys.ODOM)[-1].v == pytest.approx(0.3, abs=0.02)
    finally:
        live.close()  # svc.stop(): the ramp from 0.3 m/s at 0.4 m/s^2, then the hold
    odo = live.bus.sent(keys.ODOM)[n_before:]
    # measured speeds: the wheels' velocity loop overshoots the ramp by a little at standstill
    assert len(odo) > 50 and abs(odo[-1].v) < 0.02 and odo[0].v > 0.2
    assert all(a.v >= b.v - 0.01 for a, b in zip(odo, odo[1:], strict=False))  # braking throughout


def test_a_planner_still_commanding_during_shutdown_does_not_hold_off_the_ramp():
    """SIGTERM while the planner still sends 0.3 m/s at 100 Hz (its subscription undeclared late, or
    never): those commands must be ignored, so that they go stale and the ramp brakes the wheels to
    standstill before drive disarms. Taken, they held the wheels at 0.3 m/s until shutdown_time_s ran
    out, and drive disarmed them still rolling."""
    live = _LiveDrive()
    done = threading.Event()

    def planner():
        while not done.is_set():
            live.bus.subs[live.cmd_key](m.VelocityCommand(v=0.3, w=0.0), live.cmd_key)
            time.sleep(0.01)

    th = threading.Thread(target=planner, name="planner-after-sigterm", daemon=True)
    try:
        live.arm()
        live.run(1.0, v=0.3)
        assert live.bus.sent(keys.ODOM)[-1].v == pytest.approx(0.3, abs=0.02)
        n = len(live.bus.sent(keys.ODOM))
        th.start()
        t0 = time.monotonic()
        live.svc.stop()
        took = time.monotonic() - t0
    finally:
        done.set()
        if th.is_alive():
            th.join(1.0)
        live.runner.stop()
        live.emu_bus.shutdown()
    odo = live.bus.sent(keys.ODOM)[n:]
    assert len(odo) > 50 and abs(odo[-1].v) < 0.02, odo[-1].v  # at standstill when disarmed
    # stale after 0.1 s, 0.3 m/s at 0.4 m/s^2, the 0.3 s hold, and 1.5 s for a busy machine (CI's two
    # cores under the whole suite); the commands taken, the ramp only ended at shutdown_time_s (4.6 s)
    w = live.svc.config.wheels
    assert took < w.limits.stale_after_s + 0.3 / w.limits.stale_decel_mps2 + w.hold_before_disarm_s + 1.5
    assert not any(ax.armed for ax in live.emu.axes.values())


def test_a_tick_that_raises_on_the_way_down_still_disarms_the_axes():
    """SIGTERM, and the ramp's tick raises (a bug, a CAN error): drive disarms the axes anyway, and
    closes the CAN interface. Before, the exception skipped both, and the axes kept their last setpoint
    until their watchdog expired (forever without one)."""
    live = _LiveDrive()
    try:
        live.arm()
        live.run(1.0, v=0.3)
        assert all(ax.armed for ax in live.emu.axes.values())

        def broken(_t):
            raise RuntimeError("tick failed")

        live.svc.controller.tick = broken
        live.svc.stop()
        deadline = time.monotonic() + 0.3  # under the watchdog's 0.5 s: drive's disarm, not the watchdog's
        while any(ax.armed for ax in live.emu.axes.values()) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not any(ax.armed for ax in live.emu.axes.values())
    finally:
        live.runner.stop()
        live.emu_bus.shutdown()


def test_health_is_error_when_an_axis_faults_in_control():
    live = _LiveDrive()
    try:
        live.arm()
        live.run(1.0)
        with live.runner.lock:
            live.emu.axis(0).receive(cs.encode(cs.Estop(0)), live.emu.axis(0).t)
        live.run(0.5)
        state, detail = live.svc.health_state()
        assert state == m.health_pb2.SERVICE_STATE_ERROR
        assert "odrive0: ESTOP_REQUESTED" in detail and "braking to standstill" in detail
        live.run(1.5)  # 0.3 m/s at 0.4 m/s^2, then the hold
        state, detail = live.svc.health_state()
        assert state == m.health_pb2.SERVICE_STATE_ERROR and "halted, axes disarmed" in detail
        with live.runner.lock:
            assert not any(ax.armed for ax in live.emu.axes.values())
    finally:
        live.close()


def test_health_is_error_when_drive_refuses_to_arm_a_latched_fault():
    ch = f"t_drive_svc_{next(_chan)}"
    emu = ODriveEmulator([ODriveAxisConfig(node_id=0), ODriveAxisConfig(node_id=1)])
    emu.axis(0).error = cs.AxisError.ESTOP_REQUESTED
    emu_bus = can.Bus(interface="virtual", channel=ch)
    runner = EmulatorRunner(emu, emu_bus).start()
    svc = Drive(DriveServiceConfig(can=CanConfig(interface="virtual", channel=ch)), StandInBus("drive"))
    try:
        svc.start()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and (svc.status is None or not svc.status.fault):
            svc.tick(time.monotonic())
            time.sleep(0.01)
        state, detail = svc.health_state()
        assert state == m.health_pb2.SERVICE_STATE_ERROR
        assert "odrive0: ESTOP_REQUESTED" in detail and "not arming" in detail
        with runner.lock:
            assert emu.axis(0).error == cs.AxisError.ESTOP_REQUESTED and not emu.axis(1).armed
    finally:
        svc.stop()
        runner.stop()
        emu_bus.shutdown()


def test_odometry_is_stamped_when_its_estimates_were_taken():
    """Sensing carries each scan by the pose at the scan's stamp: odometry stamped at drive's tick, not
    at its encoder estimates' time, trailed the wheels by 5-6 ms. The stamp is the estimates' own time:
    at or before its sending, by no more than their freshness limit."""
    live = _LiveDrive()
    try:
        live.arm()
        sent = []
        put = live.svc.out.put

        def recording_put(msg, source_stamp_ns=None):
            if isinstance(msg, m.Odometry):
                sent.append((source_stamp_ns, m.now_ns()))
            put(msg, source_stamp_ns=source_stamp_ns)

        live.svc.out.put = recording_put
        live.run(0.5, v=0.3)
    finally:
        live.close()
    assert len(sent) > 20 and all(s is not None for s, _ in sent)
    lags = [(now - s) / 1e9 for s, now in sent]
    assert min(lags) >= 0.0 and max(lags) <= live.svc.config.wheels.estimate_timeout_s + 0.02
    assert sorted(s for s, _ in sent) == [s for s, _ in sent]  # in order


def test_odometry_stamps_never_step_back_by_the_jitter_of_reading_two_clocks(monkeypatch):
    """Each stamp was the wall clock less the estimates' age on the monotonic one, both read anew: one
    estimate republished by the next tick, or the next estimate, came out ~0.2 us earlier under load,
    and the bus dropped that odometry as going backwards. A step back of the clock itself stays."""
    from hilo.drive import service as drive_service

    svc = Drive(DriveServiceConfig(), StandInBus("drive"))
    wall = iter([10_000_000_000, 9_999_999_000, 8_000_000_000])  # ns: read, read 1 us late, stepped back
    monkeypatch.setattr(drive_service.m, "now_ns", lambda: next(wall))
    monkeypatch.setattr(drive_service.time, "monotonic", lambda: 5.0)
    first = svc._odometry_stamp(4.99)
    assert first == 9_990_000_000
    assert svc._odometry_stamp(4.99) == first  # the same estimates again: the same stamp
    assert svc._odometry_stamp(4.9900001) == first  # 0.1 us newer, read 0.9 us under the first
    assert svc._odometry_stamp(4.995) == 7_995_000_000  # the clock stepped back 2 s: not hidden
