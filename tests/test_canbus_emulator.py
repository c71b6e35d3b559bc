"""The ODrive axis emulator, stepped with simulated time (pure logic, no bus)."""

from __future__ import annotations

import math

import pytest

from hilo.canbus import cansimple as cs
from hilo.canbus.odrive_emulator import ODriveAxisConfig, ODriveAxisEmulator, ODriveEmulator

TWO_PI = 2 * math.pi


def send(ax, msg, t):
    return [cs.decode(f) for f in ax.receive(cs.encode(msg), t)]


def arm(ax, t=0.0, mode=cs.ControlMode.VELOCITY_CONTROL):
    send(ax, cs.SetControllerMode(ax.node_id, mode, cs.InputMode.PASSTHROUGH), t)
    send(ax, cs.SetAxisState(ax.node_id, cs.AxisState.CLOSED_LOOP_CONTROL), t)
    assert ax.armed


def run(ax, t0, t1, dt=0.001, feed=None):
    frames = []
    t = t0
    while t < t1 - 1e-12:
        t = round(t + dt, 9)
        if feed is not None:
            feed(t)
        frames += [cs.decode(f) for f in ax.step(t)]
    return frames


def test_velocity_mode_first_order_with_torque_limit():
    cfg = ODriveAxisConfig(watchdog_enabled=False)
    ax = ODriveAxisEmulator(cfg)
    arm(ax)
    send(ax, cs.SetInputVel(0, 1.0, 0.0), 0.0)  # 1 rev/s step
    vels = []
    t, prev = 0.0, 0.0
    max_acc = 0.0
    while t < 1.5:
        t = round(t + 0.001, 9)
        ax.step(t)
        max_acc = max(max_acc, (ax.vel_radps - prev) / 0.001)
        prev = ax.vel_radps
        vels.append(ax.vel_radps)
    assert vels[-1] == pytest.approx(TWO_PI, rel=0.01)  # reaches the setpoint
    assert max_acc <= cfg.current_limit_a * cfg.torque_constant_nm_per_a / cfg.inertia_kgm2 + 1e-6
    assert vels[0] < 0.1 * TWO_PI  # no jump


def test_torque_mode_and_torque_limit():
    cfg = ODriveAxisConfig(watchdog_enabled=False, viscous_nm_per_radps=0.0)
    ax = ODriveAxisEmulator(cfg)
    arm(ax, mode=cs.ControlMode.TORQUE_CONTROL)
    send(ax, cs.SetInputTorque(0, 100.0), 0.0)  # far above the 10 N m limit
    ax.step(0.1)
    assert ax.torque_nm == pytest.approx(10.0)
    assert ax.vel_radps == pytest.approx(10.0 / cfg.inertia_kgm2 * 0.1, rel=1e-6)
    (tq,) = send(ax, cs.Request(0, cs.Cmd.GET_TORQUES), 0.1)
    assert tq.torque_estimate_nm == pytest.approx(10.0)


def test_cyclic_rates_default():
    ax = ODriveAxisEmulator(ODriveAxisConfig(watchdog_enabled=False))
    frames = run(ax, 0.0, 0.999)  # one second's worth: [0, 1)
    hb = [f for f in frames if isinstance(f, cs.Heartbeat)]
    enc = [f for f in frames if isinstance(f, cs.EncoderEstimates)]
    assert len(hb) == 10  # 100 ms (ODrive default)
    assert len(enc) == 100  # 10 ms (ODrive default)


def test_watchdog_disarms_on_silence_and_any_frame_feeds_it():
    cfg = ODriveAxisConfig(watchdog_timeout_s=0.5)
    ax = ODriveAxisEmulator(cfg)
    arm(ax)
    send(ax, cs.SetInputVel(0, 0.5, 0.0), 0.0)
    # fed by heartbeat-free RTR requests every 0.2 s: 'any' frame feeds (firmware 0.5.x)
    run(
        ax,
        0.0,
        2.0,
        feed=lambda t: send(ax, cs.Request(0, cs.Cmd.GET_ERROR), t) if round(t * 1000) % 200 == 0 else None,
    )
    assert ax.armed and ax.error == 0
    frames = run(ax, 2.0, 3.0)  # silence
    assert not ax.armed
    assert ax.error & cs.AxisError.WATCHDOG_TIMER_EXPIRED
    assert 2.0 + 0.5 <= ax.watchdog_expired_at <= 2.0 + 0.5 + 0.002
    hb = [f for f in frames if isinstance(f, cs.Heartbeat)][-1]
    assert hb.axis_state == cs.AxisState.IDLE and hb.axis_error & cs.AxisError.WATCHDOG_TIMER_EXPIRED
    # latched: closed loop refused until errors are cleared
    send(ax, cs.SetAxisState(0, cs.AxisState.CLOSED_LOOP_CONTROL), 3.0)
    assert not ax.armed
    (err,) = send(ax, cs.Request(0, cs.Cmd.GET_ERROR), 3.0)
    assert err.disarm_reason == cs.AxisError.WATCHDOG_TIMER_EXPIRED
    send(ax, cs.ClearErrors(0), 3.0)
    arm(ax, 3.0)


def test_watchdog_setpoint_only_mode():
    ax = ODriveAxisEmulator(ODriveAxisConfig(watchdog_timeout_s=0.3, watchdog_feed="setpoint"))
    arm(ax)
    run(ax, 0.0, 1.0, feed=lambda t: send(ax, cs.Request(0, cs.Cmd.GET_ERROR), t))
    assert not ax.armed  # requests do not feed it in this mode
    ax2 = ODriveAxisEmulator(ODriveAxisConfig(watchdog_timeout_s=0.3, watchdog_feed="setpoint"))
    arm(ax2)
    run(ax2, 0.0, 1.0, feed=lambda t: send(ax2, cs.SetInputVel(0, 0.0, 0.0), t))
    assert ax2.armed


def test_estop_latches_and_coasts():
    ax = ODriveAxisEmulator(ODriveAxisConfig(watchdog_enabled=False))
    arm(ax)
    send(ax, cs.SetInputVel(0, 1.0, 0.0), 0.0)
    run(ax, 0.0, 1.0)
    v_before = ax.vel_radps
    send(ax, cs.Estop(0), 1.0)
    assert not ax.armed and ax.error & cs.AxisError.ESTOP_REQUESTED
    run(ax, 1.0, 1.1)
    assert 0 <= ax.vel_radps < v_before  # coasting down, no motor torque
    assert ax.torque_nm == 0.0


def test_multi_axis_dispatch_by_node_id():
    emu = ODriveEmulator([ODriveAxisConfig(node_id=0), ODriveAxisConfig(node_id=1)])
    emu.receive(cs.encode(cs.SetAxisState(1, cs.AxisState.CLOSED_LOOP_CONTROL)), 0.0)
    assert emu.axis(1).armed and not emu.axis(0).armed
    ids = {f.arbitration_id for f in emu.step(0.0)}
    assert ids == {0x001, 0x009, 0x021, 0x029}
    with pytest.raises(ValueError):
        ODriveEmulator([ODriveAxisConfig(node_id=0), ODriveAxisConfig(node_id=0)])


def test_nonfinite_torque_setpoint_is_ignored_and_the_last_one_held():
    ax = ODriveAxisEmulator(ODriveAxisConfig(watchdog_enabled=False, viscous_nm_per_radps=0.0))
    arm(ax, mode=cs.ControlMode.TORQUE_CONTROL)
    send(ax, cs.SetInputTorque(0, 2.0), 0.0)
    for bad in (math.nan, math.inf, -math.inf):
        send(ax, cs.SetInputTorque(0, bad), 0.0)
        assert ax.input_torque_nm == 2.0
    ax.step(0.01)
    assert ax.torque_nm == pytest.approx(2.0)
    (tq,) = send(ax, cs.Request(0, cs.Cmd.GET_TORQUES), 0.01)
    assert tq.torque_target_nm == pytest.approx(2.0) and tq.torque_estimate_nm == pytest.approx(2.0)


def test_set_limits_ignores_nonfinite_and_negative_limits():
    ax = ODriveAxisEmulator(ODriveAxisConfig(watchdog_enabled=False, viscous_nm_per_radps=0.0))
    arm(ax, mode=cs.ControlMode.TORQUE_CONTROL)
    send(ax, cs.SetLimits(0, 3.0, 10.0), 0.0)  # taken: 10 A -> 5 N m
    assert (ax.vel_limit_revps, ax.current_limit_a, ax.torque_limit_nm) == (3.0, 10.0, 5.0)
    for bad in (math.nan, math.inf, -1.0):
        send(ax, cs.SetLimits(0, bad, 10.0), 0.0)
        assert ax.vel_limit_revps == 3.0
        send(ax, cs.SetLimits(0, 3.0, bad), 0.0)
        assert ax.current_limit_a == 10.0 and ax.torque_limit_nm == 5.0
    send(ax, cs.SetInputTorque(0, 100.0), 0.0)
    ax.step(0.01)
    assert ax.torque_nm == pytest.approx(5.0)  # still clipped to the last good limit
    send(ax, cs.SetLimits(0, 0.0, 0.0), 0.01)  # zero is a limit, not a bad value
    assert (ax.vel_limit_revps, ax.current_limit_a) == (0.0, 0.0)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_torque_mode_velocity_limiter_stops_the_wheel_at_the_velocity_limit(sign):
    cfg = ODriveAxisConfig(watchdog_enabled=False, viscous_nm_per_radps=0.0)
    ax = ODriveAxisEmulator(cfg)
    arm(ax, mode=cs.ControlMode.TORQUE_CONTROL)
    send(ax, cs.SetLimits(0, 1.0, cfg.current_limit_a), 0.0)
    send(ax, cs.SetInputTorque(0, sign * 5.0), 0.0)  # unlimited: 31 rad/s^2, 10 rev/s after 2 s
    peak = 0.0
    t = 0.0
    while t < 2.0:
        t = round(t + 0.001, 9)
        ax.step(t)
        peak = max(peak, sign * ax.vel_radps / TWO_PI)
    assert peak <= 1.0 + 1e-6  # never past the limit
    assert sign * ax.vel_radps / TWO_PI == pytest.approx(1.0, abs=0.01)  # and held there
    assert abs(ax.torque_nm) < 0.2  # the torque faded out (no losses to make up)


def test_anti_windup_a_freed_stalled_wheel_does_not_overshoot_far():
    """The velocity loop's integrator is clamped to the torque limit: a wheel held still for a second
    (the load taking the full motor torque) overshoots its setpoint by ~40 % when freed; an unclamped
    integrator (40 N m after the stall) would take it past 2.6 rev/s."""
    ax = ODriveAxisEmulator(ODriveAxisConfig(watchdog_enabled=False))
    arm(ax)
    send(ax, cs.SetInputVel(0, 1.0, 0.0), 0.0)
    ax.external_torque_nm = -ax.torque_limit_nm  # stalled: motor at its limit, no motion
    run(ax, 0.0, 1.0)
    assert ax.vel_radps == 0.0 and ax.torque_nm == pytest.approx(ax.torque_limit_nm)
    ax.external_torque_nm = 0.0  # freed
    vels = []
    run(ax, 1.0, 4.0, feed=lambda t: vels.append(ax.vel_radps / TWO_PI))
    assert max(vels) < 1.5
    assert vels[-1] == pytest.approx(1.0, abs=0.01)


def test_clear_errors_resets_the_disarm_reason():
    ax = ODriveAxisEmulator(ODriveAxisConfig(watchdog_enabled=False))
    arm(ax)
    send(ax, cs.Estop(0), 0.0)
    (err,) = send(ax, cs.Request(0, cs.Cmd.GET_ERROR), 0.0)
    assert err.active_errors == cs.AxisError.ESTOP_REQUESTED
    assert err.disarm_reason == cs.AxisError.ESTOP_REQUESTED
    send(ax, cs.ClearErrors(0), 0.0)
    (err,) = send(ax, cs.Request(0, cs.Cmd.GET_ERROR), 0.0)
    assert (err.active_errors, err.disarm_reason) == (0, 0)


def test_entering_closed_loop_feeds_the_watchdog():
    """In setpoint-only feed mode the Set_Axis_State frame does not feed it: arming long after the
    last setpoint must still start a full timeout, not expire at once."""
    ax = ODriveAxisEmulator(ODriveAxisConfig(watchdog_timeout_s=0.5, watchdog_feed="setpoint"))
    send(ax, cs.SetInputVel(0, 0.0, 0.0), 0.0)
    run(ax, 0.0, 2.0)  # idle: the watchdog does not run
    arm(ax, 2.0)
    run(ax, 2.0, 2.4)
    assert ax.armed and ax.error == 0
    run(ax, 2.4, 3.0)
    assert not ax.armed and ax.error & cs.AxisError.WATCHDOG_TIMER_EXPIRED
    assert 2.5 <= ax.watchdog_expired_at <= 2.5 + 0.002
