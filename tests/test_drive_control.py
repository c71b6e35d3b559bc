"""Pure drive algorithms: mixing, limits, stale ramp and hold, torque variant, odometry."""

from __future__ import annotations

import math
import random

import pytest

from hilo.algorithms.drive_control import (
    DiffDriveGeometry,
    DiffDriveOdometry,
    DriveLimits,
    TorqueCommandFilter,
    TorqueLimits,
    TorqueSetpoint,
    TwistLimiter,
    VelocityCommandFilter,
    twist_to_wheels,
    wheels_to_twist,
)

G = DiffDriveGeometry()
L = DriveLimits()
EPS = 1e-9


def test_mixing_round_trip_and_signs():
    for v, w in [(0.5, 0.0), (0.0, 1.0), (-0.3, 0.4), (0.7, -0.9)]:
        wl, wr = twist_to_wheels(v, w, G)
        assert wheels_to_twist(wl, wr, G) == pytest.approx((v, w))
    wl, wr = twist_to_wheels(0.0, 1.0, G)  # turning left: right wheel forward
    assert wr > 0 > wl and wr == pytest.approx(0.25 / 0.1)


def _check_step(prev, out, dt, lim=L, decel=None):
    """Every limit, against the previous output, with float slack."""
    decel = lim.max_decel_mps2 if decel is None else decel
    assert abs(out.v_mps) <= lim.max_speed_mps + EPS
    assert abs(out.w_radps) <= lim.max_yaw_rate_radps + EPS
    assert abs(out.left_radps) <= lim.max_wheel_speed_radps + EPS
    assert abs(out.right_radps) <= lim.max_wheel_speed_radps + EPS
    dt = min(dt, lim.max_dt_s)
    assert abs(out.left_radps - prev.left_radps) <= lim.max_wheel_accel_radps2 * dt + EPS
    assert abs(out.right_radps - prev.right_radps) <= lim.max_wheel_accel_radps2 * dt + EPS
    dv = out.v_mps - prev.v_mps
    braking = abs(out.v_mps) < abs(prev.v_mps) or out.v_mps * prev.v_mps < 0
    assert abs(dv) <= (decel if braking else lim.max_accel_mps2) * dt + 1e-7
    assert out.v_mps * prev.v_mps >= -EPS  # never jumps through zero
    assert abs(out.w_radps - prev.w_radps) <= lim.max_yaw_accel_radps2 * dt + 1e-7


def test_limits_hold_whatever_the_command():
    rng = random.Random(3)
    lim = TwistLimiter(G, L)
    wild = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, 5.0, -5.0]
    prev = lim.output
    for _ in range(5000):
        pick = lambda: rng.choice(wild) if rng.random() < 0.3 else rng.uniform(-3, 3)  # noqa: E731
        dt = rng.choice([0.01, 0.01, 0.005, 0.2, 0.0, -0.01, math.nan])
        out = lim.update(pick(), pick(), dt)
        assert all(math.isfinite(x) for x in (out.v_mps, out.w_radps, out.left_radps, out.right_radps))
        if math.isfinite(dt) and dt > 0:
            _check_step(prev, out, dt)
        else:
            assert out == prev
        prev = out


def test_a_wheel_at_its_speed_limit_never_holds_the_robot_back():
    """After a turn at full speed (a wheel on its speed limit), every target within the limits is
    reached, within every limit on every tick: slowing down and stopping while turning most of all."""
    rng = random.Random(11)
    for k in range(60):
        lim = TwistLimiter(G, L)
        first = (1.5, rng.choice([-1.0, 1.0]) * rng.uniform(0.41, 1.2))  # beyond 0.4 rad/s a wheel clamps
        for _ in range(400):
            out = lim.update(*first, 0.01)
        assert max(abs(out.left_radps), abs(out.right_radps)) == pytest.approx(L.max_wheel_speed_radps)
        then = (0.0, 1.2) if k == 0 else (rng.uniform(0.0, 1.5), rng.uniform(-1.2, 1.2))
        v_t, w_t = lim.clamp_target(*then)
        prev = out
        for _ in range(600):  # 6 s: from any twist to any other within the accel limits
            out = lim.update(*then, 0.01)
            _check_step(prev, out, 0.01)
            prev = out
        assert (out.v_mps, out.w_radps) == pytest.approx((v_t, w_t), abs=1e-6), (first, then)


def test_wheel_limit_keeps_curvature():
    lim = TwistLimiter(G, DriveLimits(max_wheel_speed_radps=6.0))
    v, w = lim.clamp_target(1.0, 1.0)
    wl, wr = twist_to_wheels(v, w, G)
    assert max(abs(wl), abs(wr)) == pytest.approx(6.0)
    assert w / v == pytest.approx(1.0)


def test_stale_commands_ramp_to_standstill_within_decel_and_hold():
    f = VelocityCommandFilter(G, L)
    dt, t = 0.01, 0.0
    prev = f.update(t)
    last_cmd_t = None
    ramp_start = None
    for k in range(1, 700):
        t = k * dt
        if t <= 3.0:
            f.command(0.8, 0.3, t)
            last_cmd_t = t
        sp = f.update(t)
        _check_step(prev, sp, dt, decel=L.max_decel_mps2)
        if t > 3.0:
            assert abs(sp.v_mps) <= abs(prev.v_mps) + EPS  # only slowing
            if sp.stale and ramp_start is None:
                ramp_start = t
            # the stale ramp brakes at stale_decel at most
            assert prev.v_mps - sp.v_mps <= L.stale_decel_mps2 * dt + 1e-7
        prev = sp
    assert ramp_start is not None and ramp_start - last_cmd_t <= L.stale_after_s + dt + EPS
    assert sp.stale and sp.holding and sp.v_mps == 0.0 and sp.left_radps == 0.0
    # reaching standstill from 0.8 m/s at 0.4 m/s^2 takes 2 s: hold well before t = 7
    assert f.stale_count == 1


def test_stale_ramp_in_a_turn_keeps_every_wheel_within_the_ramp():
    """Commands stop mid-turn (0.8 m/s, 1 rad/s): each wheel's rim slows at the ramp's decel at most
    (v and w slewed apart braked the outer wheel at 1.15 m/s^2), along the same arc, to a hold."""
    f = VelocityCommandFilter(G, L)
    dt, t = 0.01, 0.0
    f.update(t)
    for k in range(1, 301):  # 3 s of commands: up to speed
        t = k * dt
        f.command(0.8, 1.0, t)
        prev = f.update(t)
    r = G.wheel_radius_m
    curvature = prev.w_radps / prev.v_mps
    assert prev.v_mps > 0.5 and abs(prev.right_radps) != abs(prev.left_radps)
    for k in range(301, 800):
        t = k * dt
        sp = f.update(t)
        for a, b in ((prev.left_radps, sp.left_radps), (prev.right_radps, sp.right_radps)):
            assert abs(b) <= abs(a) + EPS  # only slowing
            assert (abs(a) - abs(b)) * r <= L.stale_decel_mps2 * dt + 1e-9
        if sp.v_mps > 1e-3:
            assert sp.w_radps / sp.v_mps == pytest.approx(curvature, rel=1e-9)
        prev = sp
    assert sp.holding and sp.left_radps == 0.0 and sp.right_radps == 0.0


def test_a_turn_in_while_slowing_turns_at_the_turn_rate_limit():
    """Cruising at 1 m/s, then a turn commanded while v falls a little (the planner's commands do): the
    turn rate rises at its own limit. (A cap on each wheel's braking, tried 2026-12-25, took 0.4-0.7 s
    here to reach 0.8 rad/s instead of 0.27, and lagged the live chain's turns: see TwistLimiter.)"""
    for v_next in (1.0, 0.9999, 0.8):
        f = VelocityCommandFilter(G, L)
        dt, t = 0.01, 0.0
        f.update(t)
        for k in range(1, 301):
            t = k * dt
            f.command(1.0, 0.0, t)
            f.update(t)
        for k in range(301, 400):
            t = k * dt
            f.command(v_next, 0.8, t)
            if f.update(t).w_radps >= 0.8 - 1e-9:
                break
        assert t - 3.0 <= 0.8 / L.max_yaw_accel_radps2 + dt + 1e-9


def test_a_forced_stop_brakes_on_the_stale_ramp_whatever_the_commands():
    """update(t, stop=True) (an axis lost, drive shutting down): fresh commands keep coming, yet the
    setpoint brakes at the stale ramp's decel along the arc to a hold, and reports itself stale."""
    f = VelocityCommandFilter(G, L)
    dt = 0.01
    f.update(0.0)
    for k in range(1, 301):
        f.command(1.0, 0.5, k * dt)
        prev = f.update(k * dt)
    assert prev.v_mps == pytest.approx(1.0) and not prev.stale
    r = G.wheel_radius_m
    for k in range(301, 700):
        f.command(1.0, 0.5, k * dt)  # the planner still commands
        sp = f.update(k * dt, stop=True)
        assert sp.stale
        for a, b in ((prev.left_radps, sp.left_radps), (prev.right_radps, sp.right_radps)):
            assert abs(b) <= abs(a) + EPS and (abs(a) - abs(b)) * r <= L.stale_decel_mps2 * dt + 1e-9
        prev = sp
    assert sp.holding and sp.left_radps == 0.0 and sp.right_radps == 0.0
    assert not f.update(7.0).stale and f.update(7.01).v_mps > 0.0  # without stop: the command again


def test_nan_commands_do_not_refresh_and_backward_stamps_rejected():
    f = VelocityCommandFilter(G, L)
    assert f.command(0.5, 0.0, 1.0)
    assert not f.command(math.nan, 0.0, 1.05)
    assert not f.command(0.5, math.inf, 1.06)
    assert not f.command(0.5, 0.0, 0.9)
    assert f.rejected_count == 3
    assert f.is_stale(1.11) and not f.is_stale(1.09)


def test_fresh_command_resumes_with_accel_limit():
    f = VelocityCommandFilter(G, L)
    f.update(0.0)
    for k in range(1, 101):
        f.command(1e9, 0.0, k * 0.01)
        sp = f.update(k * 0.01)
    assert sp.v_mps == pytest.approx(
        L.max_accel_mps2 * 1.0, abs=1e-6
    )  # 1 s at the accel limit, despite a huge command


def test_torque_variant():
    f = TorqueCommandFilter(TorqueLimits())
    assert f.update(0.0).torque_nm == 0.0 and f.update(0.0).stale
    f.command(25.0, 1.0)
    assert f.update(1.05).torque_nm == 10.0
    f.command(-1e12, 1.1)
    assert f.update(1.15).torque_nm == -10.0
    assert not f.command(math.nan, 1.2)
    assert f.update(1.19).torque_nm == -10.0
    sp = f.update(1.21)
    assert sp.stale and sp.torque_nm == 0.0


def test_odometry_straight_and_circle():
    odo = DiffDriveOdometry(G)
    r = G.wheel_radius_m
    # straight 1 m at 0.5 m/s
    for k in range(101):
        t = k * 0.02
        ang = 0.5 * t / r
        st = odo.update(ang, ang, 0.5 / r, 0.5 / r, t)
    assert (
        st.x_m == pytest.approx(1.0) and st.y_m == pytest.approx(0.0) and st.theta_rad == pytest.approx(0.0)
    )
    assert st.v_mps == pytest.approx(0.5) and st.w_radps == pytest.approx(0.0)
    # a full circle of radius 1 m: v = 0.5, w = 0.5
    odo.reset()
    wl, wr = twist_to_wheels(0.5, 0.5, G)
    T = 2 * math.pi / 0.5
    n = 1000
    for k in range(n + 1):
        t = k * T / n
        st = odo.update(wl * t, wr * t, wl, wr, t)
    assert math.hypot(st.x_m, st.y_m) < 1e-3  # back at the start
    assert abs(st.theta_rad) < 1e-6
    assert st.w_radps == pytest.approx(0.5)
    # bad samples are skipped
    assert odo.update(math.nan, 0, 0, 0, T + 1) == st and odo.skipped_count == 1


def test_end_stops_cut_outward_torque_only():
    lim = TorqueLimits(min_angle_rad=-0.5, max_angle_rad=2.0, end_zone_rad=0.1)
    f = TorqueCommandFilter(lim)

    def at(tau, angle):
        f.command(tau, 1.0)
        return f.update(1.01, angle)

    assert at(4.0, 1.0) == TorqueSetpoint(4.0, False, False)  # inside the range: untouched
    assert at(4.0, 1.95).torque_nm == pytest.approx(2.0) and at(4.0, 1.95).end_stop  # halfway into the zone
    assert at(4.0, 2.3) == TorqueSetpoint(0.0, False, True)  # beyond the stop: no torque outward
    assert at(-4.0, 2.3) == TorqueSetpoint(-4.0, False, False)  # back into the range: never cut
    assert at(-4.0, -0.475).torque_nm == pytest.approx(-1.0)  # the lower stop alike
    assert at(-4.0, -0.9).torque_nm == 0.0 and at(4.0, -0.9).torque_nm == 4.0
    # no joint angle (none yet, stale, NaN): no torque at all
    assert at(4.0, None) == TorqueSetpoint(0.0, False, True, True) and at(-4.0, math.nan).angle_unknown
    assert at(25.0, 1.0).torque_nm == 10.0  # the torque limit still holds
    hard = TorqueCommandFilter(TorqueLimits(max_angle_rad=2.0, end_zone_rad=0.0))
    hard.command(3.0, 1.0)
    assert hard.update(1.01, 1.999).torque_nm == 3.0 and hard.update(1.01, 2.0).torque_nm == 0.0
    assert hard.update(1.01, -50.0).torque_nm == 3.0  # no lower stop configured


def test_without_end_stops_the_angle_is_not_needed():
    f = TorqueCommandFilter(TorqueLimits())
    f.command(3.0, 1.0)
    assert f.update(1.01, None) == TorqueSetpoint(3.0, False, False)


@pytest.mark.parametrize(
    "kw",
    [
        {"min_angle_rad": 1.0, "max_angle_rad": 1.0},
        {"max_angle_rad": math.nan},
        {"end_zone_rad": -0.1},
        {"min_angle_rad": "0"},
    ],  # fmt: skip
)
def test_bad_end_stops_are_refused(kw):
    with pytest.raises(ValueError):
        TorqueCommandFilter(TorqueLimits(**kw))


def test_odometry_follows_a_half_circle_to_the_exact_arc():
    """A half circle of radius 1 m (v = 0.5, w = 0.5) in 50 steps: the midpoint rule stays on the exact
    arc (its error is O(dth^2) per unit length, here < 1e-3 m); plain Euler (heading at the step's start)
    ends ~R dth = 6 cm off to the side, an error a whole circle hides by summing to zero."""
    odo = DiffDriveOdometry(G)
    R, w = 1.0, 0.5
    wl, wr = twist_to_wheels(R * w, w, G)
    T = math.pi / w
    n = 50
    worst = 0.0
    for k in range(n + 1):
        t = k * T / n
        st = odo.update(wl * t, wr * t, wl, wr, t)
        th = w * t  # the exact arc from the origin, heading +x, turning left
        worst = max(worst, math.hypot(st.x_m - R * math.sin(th), st.y_m - R * (1 - math.cos(th))))
    assert worst < 1e-3
    assert st.x_m == pytest.approx(0.0, abs=1e-3) and st.y_m == pytest.approx(2 * R, abs=1e-3)
    assert abs(st.theta_rad) == pytest.approx(math.pi, abs=1e-9)  # pi and -pi are one heading


def test_odometry_skips_a_sample_stamped_before_the_last():
    """An estimate stamped before the last accepted one (a reordered or replayed frame) moves nothing;
    the next in-order sample integrates from the last accepted positions."""
    odo = DiffDriveOdometry(G)
    odo.update(0.0, 0.0, 0.0, 0.0, 1.0)
    st = odo.update(2.0, 2.0, 5.0, 5.0, 1.4)  # 0.2 m straight ahead
    assert st.x_m == pytest.approx(0.2)
    assert odo.update(7.0, -3.0, 9.0, -9.0, 1.3) == st and odo.skipped_count == 1  # from the past
    st = odo.update(3.0, 3.0, 5.0, 5.0, 1.6)
    assert st.x_m == pytest.approx(0.3) and st.y_m == 0.0 and st.theta_rad == 0.0
    assert st.t == 1.6 and st.v_mps == pytest.approx(0.5) and odo.skipped_count == 1


def test_bad_drive_limits_are_refused():
    """A stale ramp braking harder than max_decel would break the limit it exists to keep."""
    with pytest.raises(ValueError, match="stale_decel_mps2 may not exceed max_decel_mps2"):
        DriveLimits(stale_decel_mps2=0.6, max_decel_mps2=0.5).validate()
    with pytest.raises(ValueError, match="stale_decel_mps2"):
        VelocityCommandFilter(G, DriveLimits(stale_decel_mps2=0.51))  # the filter validates its limits
    DriveLimits(stale_decel_mps2=0.5, max_decel_mps2=0.5).validate()  # equal is allowed
    with pytest.raises(ValueError, match="max_dt_s"):
        DriveLimits(max_dt_s=0.0).validate()


@pytest.mark.parametrize("stale_s", [0.0, -0.05, math.nan, math.inf])
def test_bad_angle_staleness_is_refused(stale_s):
    """No positive age bound, no fresh joint angle ever (0) or every angle fresh forever (inf)."""
    with pytest.raises(ValueError, match="angle_stale_s must be positive"):
        TorqueCommandFilter(TorqueLimits(angle_stale_s=stale_s))


@pytest.mark.parametrize("stale_s", [0.0, -0.05, math.nan, math.inf])
def test_bad_command_staleness_is_refused(stale_s):
    """inf or NaN would hold the last torque for ever once assist is gone; 0 or less zeroes every one."""
    with pytest.raises(ValueError, match="stale_after_s must be positive and finite"):
        TorqueCommandFilter(TorqueLimits(stale_after_s=stale_s))


def test_the_joint_drive_configuration_refuses_a_bad_command_timeout_before_it_starts():
    """At configuration time (exit 2, not restarted), not when the filter is built after CAN opened."""
    from hilo.drive.controller import JointDriveConfig
    from hilo.drive.service import DriveServiceConfig

    with pytest.raises(ValueError, match="stale_after_s"):
        DriveServiceConfig(
            kind="joint", joint=JointDriveConfig(limits=TorqueLimits(stale_after_s=math.inf))
        ).validate()
