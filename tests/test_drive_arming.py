"""How drive arms the axes: the watchdog self-test (ArmingConfig.watchdog_self_test), the wheels' first
setpoints from their encoder estimates, and a shutdown before arming. DriveController and
JointDriveController against the ODrive emulator over real CAN frames, in simulated time."""

from __future__ import annotations

import math

import pytest
from test_drive_control_can import SimRig

from hilo.algorithms.drive_control import TorqueLimits
from hilo.canbus import cansimple as cs
from hilo.canbus.actuator import AxisEstimate
from hilo.core import messages as m
from hilo.drive.controller import DriveConfig, JointDriveConfig, Phase
from hilo.drive.service import ramp_to_standstill, wheels_health

TWO_PI = 2 * math.pi

SETPOINT_CMDS = (cs.Cmd.SET_INPUT_VEL, cs.Cmd.SET_INPUT_TORQUE)


def _first(statuses, phase):
    return next(s for s in statuses if s.phase is phase)


def test_the_self_test_arms_at_zero_sends_nothing_until_each_axis_expires_then_arms_for_use():
    """A cold start (no expiry latched): drive arms both axes at zero torque and sends them nothing; the
    emulated ODrives' watchdogs (0.5 s) disarm them; drive clears that expiry and arms for use."""
    cfg = DriveConfig()
    r = SimRig(drive_cfg=cfg)
    try:
        r.advance(0.2)
        r.ctl.start(r.t)
        st = r.advance(2.0, on_tick=lambda t: r.ctl.command(0.3, 0.0, t))
        t_test = _first(st, Phase.SELF_TEST).t
        t_armed = _first(st, Phase.CONTROL).t
        # the test's arm requests, then silence to both axes until each reported its expiry
        test_frames = [(t, f) for t, f in r.drive_frames() if t_test - 0.011 < t < t_armed]
        kinds = {type(f) for _, f in test_frames}
        assert kinds == {cs.SetLimits, cs.SetControllerMode, cs.SetInputTorque, cs.SetAxisState}
        assert all(t == pytest.approx(test_frames[0][0]) for t, _ in test_frames)
        assert all(f.torque_nm == 0.0 for _, f in test_frames if isinstance(f, cs.SetInputTorque))
        expired = [ax.watchdog_expired_at for ax in r.emu.axes.values()]
        assert all(x == pytest.approx(test_frames[0][0] + 0.5, abs=0.002) for x in expired)
        assert t_armed - t_test <= cfg.watchdog_timeout_s + cfg.watchdog_test_margin_s
        assert health_while_testing(st) == "watchdog self-test"
        # cleared, armed and following the commands
        clears = r.drive_frames(cs.Cmd.CLEAR_ERRORS)
        assert {f.node_id for _, f in clears} == {0, 1} and all(t >= t_armed - 1e-9 for t, _ in clears)
        end = st[-1]
        assert end.phase is Phase.CONTROL and end.armed == (True, True) and end.errors == (0, 0)
        assert end.odometry.v_mps == pytest.approx(0.3, abs=0.01)
    finally:
        r.close()


def health_while_testing(statuses) -> str:
    state, text = wheels_health(_first(statuses, Phase.SELF_TEST), (0, 0), (0, 0), 2.0)
    assert state == m.health_pb2.SERVICE_STATE_STARTING
    return text.split(":")[0]


def test_axes_without_a_watchdog_are_disarmed_and_drive_refuses_to_arm():
    """The ODrives ship with the watchdog off: a drive killed over such axes left the wheels running at
    1 m/s. The self-test finds them still in closed loop, disarms them and refuses, saying how to fix it."""
    cfg = DriveConfig()
    r = SimRig(drive_cfg=cfg, axis_cfg={"watchdog_enabled": False})
    try:
        r.advance(0.2)
        r.ctl.start(r.t)
        st = r.advance(3.0, on_tick=lambda t: r.ctl.command(0.5, 0.0, t))
        t_test = _first(st, Phase.SELF_TEST).t
        refused = _first(st, Phase.REFUSED)
        assert refused.t - t_test == pytest.approx(
            cfg.watchdog_timeout_s + cfg.watchdog_test_margin_s, abs=0.011
        )
        assert "odrive0, odrive1: still in closed-loop control" in refused.fault
        assert "axis.config.enable_watchdog" in refused.fault
        assert st[-1].phase is Phase.REFUSED and not any(ax.armed for ax in r.emu.axes.values())
        # after the test's arm requests at zero, nothing but the disarm: no setpoint ever moved a wheel
        after = [f for t, f in r.drive_frames() if t > t_test + 1e-9]
        assert [type(f) for f in after] == [cs.SetAxisState, cs.SetAxisState]
        assert all(f.state == cs.AxisState.IDLE for f in after)
        assert max(abs(v) for v in r.wheel_speeds_mps()) < 1e-6
        state, text = wheels_health(st[-1], (0, 0), (0, 0), 2.0)
        assert state == m.health_pb2.SERVICE_STATE_ERROR and "still in closed-loop control" in text
    finally:
        r.close()


def test_a_latched_expiry_is_proof_enough_and_a_watchdog_slower_than_configured_fails():
    """An axis showing a lone watchdog expiry (what a dead drive leaves) is not tested again: with both
    latched, drive arms at once. With one latched, only the other is tested; an ODrive whose watchdog is
    slower than watchdog_timeout_s (2 s against 0.5) fails it."""
    r = SimRig(drive_cfg=DriveConfig())
    try:
        for ax in r.emu.axes.values():
            ax.error = cs.AxisError.WATCHDOG_TIMER_EXPIRED
        r.advance(0.2)
        r.ctl.start(r.t)
        st = r.advance(0.5)
        assert not any(s.phase is Phase.SELF_TEST for s in st) and st[-1].phase is Phase.CONTROL
    finally:
        r.close()
    r = SimRig(drive_cfg=DriveConfig(), axis_cfg={"watchdog_timeout_s": 2.0})
    try:
        r.emu.axis(0).error = cs.AxisError.WATCHDOG_TIMER_EXPIRED
        r.advance(0.2)
        r.ctl.start(r.t)
        st = r.advance(2.0)
        t_test = _first(st, Phase.SELF_TEST).t
        tested = {f.node_id for t, f in r.drive_frames(cs.Cmd.SET_AXIS_STATE) if t <= t_test + 1e-9}
        assert tested == {1}
        assert _first(st, Phase.REFUSED).fault.startswith("odrive1: still in closed-loop control")
    finally:
        r.close()


def _coast_from(speed_radps: float, drive: bool, **axis_cfg):
    """A rig whose wheels turn at speed_radps, unarmed, and (drive) a drive started over them: the
    wheel speeds (m/s) every 10 ms for 1.5 s, the statuses and the rig."""
    r = SimRig(drive_cfg=DriveConfig(), axis_cfg=axis_cfg)
    for ax in r.emu.axes.values():
        ax.vel_radps = speed_radps if ax.node_id == 0 else -speed_radps
    speeds, st = [], []
    if drive:
        r.ctl.start(r.t)
    for _ in range(150):
        st += r.advance(round(r.t + 0.01, 9), tick_every=10 if drive else None)
        speeds.append(r.wheel_speeds_mps())
    return speeds, st, r


def test_the_self_test_never_brakes_a_turning_wheel():
    """The self-test arms in torque control at zero torque: wheels that turn (a rollator pushed while
    drive starts) coast on exactly as with no drive at all, until the test has passed; then drive arms
    them at their speed and the stale ramp brakes them within its limit."""
    free, _, r0 = _coast_from(8.0, drive=False)
    r0.close()
    speeds, st, r = _coast_from(8.0, drive=True)
    try:
        t_test, t_armed = _first(st, Phase.SELF_TEST).t, _first(st, Phase.CONTROL).t
        during = [k for k in range(150) if t_test + 0.01 <= 0.01 * (k + 1) < t_armed - 0.01]
        assert len(during) > 40
        for k in during:
            assert speeds[k] == pytest.approx(free[k], abs=1e-6)  # not braked, not driven
        modes = {f.control_mode for t, f in r.drive_frames(cs.Cmd.SET_CONTROLLER_MODE) if t < t_armed}
        assert modes == {cs.ControlMode.TORQUE_CONTROL}
        # armed for use at the speed the wheels coast at (their estimate, a tick old)
        want = free[int(round(t_armed / 0.01)) - 2]
        first = {f.node_id: f for _, f in r.drive_frames(cs.Cmd.SET_INPUT_VEL, after=t_armed - 1e-9)[:2]}
        r_wheel = r.ctl.config.geometry.wheel_radius_m
        for node in (0, 1):
            assert abs(first[node].vel_revps) * TWO_PI * r_wheel == pytest.approx(want[node], abs=0.01)
    finally:
        r.close()


def test_wheels_a_dead_drive_left_running_without_a_watchdog_coast_to_a_stop_and_drive_refuses():
    """The runaway the self-test is for: a drive killed at 1 m/s over axes without a watchdog left both
    wheels at 1 m/s. The new drive's self-test takes them to zero torque (they coast), finds them still
    in closed loop, disarms them and refuses: they coast to a stop."""
    r = SimRig(drive_cfg=DriveConfig(watchdog_self_test=False), axis_cfg={"watchdog_enabled": False})
    try:
        r.advance(0.2)
        r.ctl.start(r.t)
        r.advance(3.0, on_tick=lambda t: r.ctl.command(1.0, 0.0, t))
        r.advance(5.0, tick_every=None)  # drive dead
        assert r.wheel_speeds_mps() == pytest.approx((1.0, 1.0), abs=0.01)  # still running, no watchdog
        from hilo.drive.controller import DriveController

        r.ctl = DriveController(r.ctl.left, r.ctl.right, DriveConfig())
        r.ctl.start(r.t)
        st = r.advance(7.0)
        assert st[-1].phase is Phase.REFUSED and "still in closed-loop control" in st[-1].fault
        assert not any(ax.armed for ax in r.emu.axes.values())
        assert max(r.wheel_speeds_mps()) < 0.9  # coasting down, nothing driving them
    finally:
        r.close()


def test_a_lost_arm_request_is_sent_again_and_a_silent_axis_is_reported_lost():
    """The self-test's arm request lost on the way (drive's frames not reaching the ODrives for 0.3 s):
    it is sent again after arm_retry_s and the test passes from there. An axis whose heartbeats stop
    during the test is reported lost, not as running without a watchdog."""
    cfg = DriveConfig()
    r = SimRig(drive_cfg=cfg)
    try:
        r.advance(0.2)
        r.frames_lost = True
        r.ctl.start(r.t)
        st = r.advance(0.5)
        r.frames_lost = False
        st += r.advance(2.5)
        requests = [t for t, f in r.drive_frames(cs.Cmd.SET_AXIS_STATE) if t < _first(st, Phase.CONTROL).t]
        assert len(set(requests)) == 2 and max(requests) - min(requests) == pytest.approx(
            cfg.arm_retry_s, abs=0.011
        )
        assert st[-1].phase is Phase.CONTROL and st[-1].armed == (True, True)
    finally:
        r.close()
    r = SimRig(drive_cfg=cfg)
    try:
        r.advance(0.2)
        r.ctl.start(r.t)
        st = r.advance(r.t + 0.2)
        assert st[-1].phase is Phase.SELF_TEST
        r.emu.axis(1).config.heartbeat_period_s = 0.0  # its heartbeats stop
        st += r.advance(r.t + 1.0)
        refused = _first(st, Phase.REFUSED)
        assert "odrive1: no heartbeat for" in refused.fault and "axis lost" in refused.fault
        assert "without a watchdog feed" not in refused.fault
    finally:
        r.close()


def test_one_corrupt_or_too_fast_encoder_estimate_never_becomes_a_setpoint():
    """The wheels are armed at their measured speed. One estimate frame of 20 rad/s (above the 16 rad/s
    limit) just before arming drove the left wheel to 1.7 m/s with no command sent: now drive arms only
    on two successive estimates that agree, within max_wheel_speed_radps."""
    r = SimRig()
    try:
        left = r.ctl.left
        r.advance(0.2)
        real = left.estimate
        glitch = {"on": True}

        def estimate():
            e = real()
            return AxisEstimate(e.pos_rad, 20.0, e.stamp_s) if glitch["on"] and e is not None else e

        left.estimate = estimate  # every estimate reads 20 rad/s: consistent, but over the limit
        r.ctl.start(r.t)
        st = r.advance(0.3)
        assert all(s.phase is Phase.WAITING for s in st) and r.drive_frames() == []
        assert "odrive0 wheel within max_wheel_speed_radps (turning at 20.0 rad/s)" in st[-1].waiting_for
        # one corrupt frame among true ones: arming waits for the next pair that agrees
        glitch["on"] = False
        r.ctl.start(r.t)
        st = r.advance(0.01)
        glitch["on"] = True
        st += r.advance(r.t + 0.01)
        glitch["on"] = False
        st += r.advance(r.t + 0.05)
        arms = r.drive_frames(cs.Cmd.SET_INPUT_VEL)
        assert arms and all(abs(f.vel_revps) < 0.01 for _, f in arms)
        assert _first(st, Phase.CONTROL).t >= r.t - 0.05 + 0.01 - 1e-9
        assert max(abs(v) for v in r.wheel_speeds_mps()) < 0.01
    finally:
        r.close()


def test_a_shutdown_before_arming_never_arms():
    """SIGTERM while drive waits (or self-tests): the shutdown's ramp does not tick it, so nothing is
    armed on the way out (a tick would have armed both axes, held them 0.3 s, then disarmed them)."""
    r = SimRig(drive_cfg=DriveConfig())
    try:
        r.advance(0.2)
        r.ctl.start(r.t)
        st = r.advance(r.t + 0.01)  # one estimate heard: the next tick would start the self-test
        assert st[-1].phase is Phase.WAITING and r.drive_frames() == []
        assert ramp_to_standstill(
            r.ctl, lambda: r.t, lambda dt: r.advance(r.t + dt, tick_every=None), 0.01, 5.0
        )
        r.ctl.stop()
        r.pump()
        assert all(f.state == cs.AxisState.IDLE for _, f in r.drive_frames(cs.Cmd.SET_AXIS_STATE))
        assert not any(ax.armed for ax in r.emu.axes.values())
    finally:
        r.close()


def test_the_joint_self_tests_its_axis_and_waits_for_its_angle_within_the_end_stops():
    cfg = JointDriveConfig(limits=TorqueLimits(min_angle_rad=-0.3, max_angle_rad=2.2))
    r = SimRig(nodes=(2,), joint=True, joint_cfg=cfg)
    try:
        ax = r.emu.axis(2)
        ax.pos_rad = 3.0  # the encoder's zero elsewhere than the range was set in
        r.advance(0.2)
        r.ctl.start(r.t)
        st = r.advance(0.5)
        assert all(s.phase is Phase.WAITING for s in st) and r.drive_frames() == []
        assert "within its end stops [-0.3, 2.2] rad (at 3.00 rad" in st[-1].waiting_for
        ax.pos_rad = 1.0
        st = r.advance(2.0, on_tick=lambda t: r.ctl.command(1.0, t))
        t_test, t_armed = _first(st, Phase.SELF_TEST).t, _first(st, Phase.CONTROL).t
        assert ax.watchdog_expired_at is not None and t_test < ax.watchdog_expired_at < t_armed
        assert [f.torque_nm for t, f in r.drive_frames(cs.Cmd.SET_INPUT_TORQUE) if t < t_armed] == [0.0]
        assert st[-1].phase is Phase.CONTROL and st[-1].armed and ax.error == 0
    finally:
        r.close()
    r = SimRig(nodes=(2,), joint=True, joint_cfg=JointDriveConfig(), axis_cfg={"watchdog_enabled": False})
    try:
        r.advance(0.2)
        r.ctl.start(r.t)
        st = r.advance(2.0, on_tick=lambda t: r.ctl.command(1.0, t))
        assert st[-1].phase is Phase.REFUSED and "odrive2: still in closed-loop control" in st[-1].fault
        assert not r.emu.axis(2).armed
        assert all(f.torque_nm == 0.0 for _, f in r.drive_frames(cs.Cmd.SET_INPUT_TORQUE))
    finally:
        r.close()


def test_the_self_test_settings_must_be_positive():
    for name in ("watchdog_timeout_s", "watchdog_test_margin_s", "arm_estimate_agreement_radps"):
        with pytest.raises(ValueError, match=name):
            DriveConfig(**{name: math.nan}).validate()
