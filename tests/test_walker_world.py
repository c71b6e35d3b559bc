"""The walker's simulated world: laser ray casting, reference rollator, base, gait, profiles."""

from __future__ import annotations

import time

import numpy as np
import pytest

from hilo.algorithms.walker_world import base as B
from hilo.algorithms.walker_world import gait as G
from hilo.algorithms.walker_world import laser as L
from hilo.algorithms.walker_world import profiles as P
from hilo.algorithms.walker_world import reference as R
from hilo.algorithms.walker_world import user as U
from hilo.algorithms.walker_world.world import WalkerWorld
from hilo.data.trajectory import LASER_PERIOD_S, Trajectory

DT = LASER_PERIOD_S


def straight_walk(speed=1.0, dur=20.0, heading=0.0):
    t = np.arange(0, dur, DT)
    d = np.array([np.cos(heading), np.sin(heading)])
    return Trajectory(t=t, xy=speed * t[:, None] * d, vxy=np.tile(speed * d, (len(t), 1)), source="synthetic")


# ---- laser ----


def test_laser_geometry_is_the_hokuyo_family():
    cfg = L.LaserConfig()
    assert cfg.n_beams == 682
    assert np.degrees(cfg.angle_increment) == pytest.approx(0.3515625)
    assert np.degrees(cfg.angle_max - cfg.angle_min + cfg.angle_increment) == pytest.approx(239.77, abs=0.01)
    g = cfg.geometry()
    assert g["n_beams"] == len(cfg.angles) and g["range_max"] == 4.0


def test_circle_ranges_exact():
    scene = L.Scene(circles=np.array([[2.0, 0.0]]), radii=np.array([0.1]))
    ang = np.radians(np.linspace(-10, 10, 201))
    r = L.cast(np.zeros(2), ang, scene)
    assert r[100] == pytest.approx(1.9)
    # a ray at angle a hits iff |2 sin a| <= 0.1, at 2 cos a - sqrt(0.01 - 4 sin^2 a)
    hit = np.abs(2 * np.sin(ang)) <= 0.1
    assert np.all(np.isfinite(r[hit])) and np.all(np.isinf(r[~hit]))
    expect = 2 * np.cos(ang[hit]) - np.sqrt(0.01 - 4 * np.sin(ang[hit]) ** 2)
    assert np.allclose(r[hit], expect)


def test_occlusion_of_one_leg_by_the_other():
    ang = np.radians(np.linspace(-15, 15, 301))
    far = L.Scene(circles=np.array([[1.5, 0.03]]), radii=np.array([0.06]))
    both = L.Scene(circles=np.array([[1.0, 0.0], [1.5, 0.03]]), radii=np.array([0.06, 0.06]))
    r_far = L.cast(np.zeros(2), ang, far)
    r_both = L.cast(np.zeros(2), ang, both)
    assert np.all(r_both[np.isfinite(r_far)] <= r_far[np.isfinite(r_far)] + 1e-12)
    seen_far = np.sum(np.abs(r_both - 1.5) < 0.07)
    assert seen_far < np.sum(np.isfinite(r_far)) / 3  # most of the far leg is hidden
    assert np.nanmin(r_both) == pytest.approx(0.94)


def test_walls_of_a_rectangle_room():
    scene = L.Scene(segments=L.rectangle_room(-1, -2, 3, 2))
    r = L.cast(np.zeros(2), np.radians([0.0, 90.0, 180.0, 45.0, -90.0]), scene)
    assert np.allclose(r, [3.0, 2.0, 1.0, 2 * np.sqrt(2), 2.0])


def test_a_circle_behind_the_ray_origin_is_not_hit():
    # a leg behind the laser lies on the ray's line at t = -1.1 (and -0.9): no return, not a negative range
    behind = L.Scene(circles=np.array([[-1.0, 0.0]]), radii=np.array([0.1]))
    assert np.isinf(L.cast(np.zeros(2), np.array([0.0]), behind)).all()
    both = L.Scene(circles=np.array([[-1.0, 0.0], [2.0, 0.0]]), radii=np.array([0.1, 0.1]))
    assert L.cast(np.zeros(2), np.array([0.0, np.pi]), both) == pytest.approx([1.9, 0.9])
    # in a scan: the leg in the blind sector behind the sensor leaves the beams in front without return
    laser = L.Laser(L.LaserConfig(dropout_prob=0.0))
    r = laser.scan((0.0, 0.0, np.pi), behind, noise=False)  # laser at the origin looking along +x
    assert np.isinf(r).all()


def test_wall_segments_end_where_they_end():
    # a short board across the front (x = 1, |y| <= 0.2) before a long wall at x = 3
    board = np.array([[[1.0, -0.2], [1.0, 0.2]]])
    wall = np.array([[[3.0, -10.0], [3.0, 10.0]]])
    ang = np.radians(np.linspace(-40, 40, 161))
    r = L.cast(np.zeros(2), ang, L.Scene(segments=np.concatenate([board, wall])))
    on_board = np.abs(np.tan(ang)) <= 0.2
    assert 0 < on_board.sum() < len(ang)
    assert np.allclose(r[on_board], 1.0 / np.cos(ang[on_board]))
    assert np.allclose(r[~on_board], 3.0 / np.cos(ang[~on_board]))  # past either end of the board
    # the board alone: a ray past its end (its line at y = 1, u = 1.5) or before its start sees nothing
    r = L.cast(np.zeros(2), np.radians([0.0, 45.0, -45.0]), L.Scene(segments=board))
    assert r[0] == pytest.approx(1.0) and np.isinf(r[1:]).all()


def test_returns_closer_than_range_min_are_no_returns():
    laser = L.Laser(L.LaserConfig(dropout_prob=0.0))
    # a wall 10 mm in front of the laser (at the origin, looking along +x): true range 0.01 / cos(a)
    scene = L.Scene(segments=np.array([[[0.01, -1.0], [0.01, 1.0]]]))
    r = laser.scan((0.0, 0.0, np.pi), scene, noise=False)
    a = laser.cfg.angles
    truth = np.where(np.cos(a) > 0, 0.01 / np.cos(a), np.inf)
    close = truth < laser.cfg.range_min
    assert close.sum() > 100 and np.isnan(r[close]).all()
    far = (truth > laser.cfg.range_min + 1e-6) & np.isfinite(truth) & (truth < 1.0)
    assert far.sum() > 10 and np.allclose(r[far], truth[far], rtol=1e-5)


def test_laser_mount_offset_and_yaw_in_the_world():
    cfg = L.LaserConfig(mount_x_m=0.3, mount_y_m=0.1, mount_yaw=np.pi, dropout_prob=0.0)
    laser = L.Laser(cfg)
    # robot at (1, 2) heading +y: 0.3 m forward is +y, 0.1 m to its left is -x; the laser faces -y
    x, y, th = laser.pose_in_world((1.0, 2.0, np.pi / 2))
    assert (x, y) == pytest.approx((0.9, 2.3)) and th == pytest.approx(1.5 * np.pi)
    # heading 0.6 rad: forward (cos, sin) 0.6, left (-sin, cos) 0.6
    c, s = np.cos(0.6), np.sin(0.6)
    x, y, th = laser.pose_in_world((-0.5, 0.4, 0.6))
    assert (x, y) == pytest.approx((-0.5 + 0.3 * c - 0.1 * s, 0.4 + 0.3 * s + 0.1 * c))
    assert th == pytest.approx(0.6 + np.pi)
    # the scan is taken from there: a leg 1.3 m behind the robot's laser, on its boresight
    scene = L.Scene(circles=np.array([[0.9, 1.0]]), radii=np.array([0.06]))
    r = laser.scan((1.0, 2.0, np.pi / 2), scene, noise=False)
    assert r[np.argmin(np.abs(cfg.angles))] == pytest.approx(1.3 - 0.06, abs=1e-6)


def test_laser_faces_back_from_the_robot_and_marks_no_returns():
    laser = L.Laser(L.LaserConfig(dropout_prob=0.0))
    # robot at (1, 0) heading +x: its laser looks towards -x, where the leg is
    scene = L.Scene(circles=np.array([[0.0, 0.0]]), radii=np.array([0.06]))
    r = laser.scan((1.0, 0.0, 0.0), scene, noise=False)
    front = np.argmin(np.abs(laser.cfg.angles))
    assert r[front] == pytest.approx(0.94, abs=1e-6)
    assert np.isinf(r[0]) and np.isinf(r[-1])  # nothing else in range: no return


def test_laser_noise_and_dropouts():
    cfg = L.LaserConfig(dropout_prob=0.01)
    laser = L.Laser(cfg, seed=1)
    near = L.Scene(segments=L.rectangle_room(-0.5, -5, 50, 5))  # back wall at 0.5 m
    far = L.Scene(segments=L.rectangle_room(-3.0, -50, 50, 50))  # back wall at 3 m
    front = np.abs(cfg.angles) < np.radians(2)
    rn = np.array([laser.scan((0, 0, 0), near)[front] for _ in range(200)])
    rf = np.array([laser.scan((0, 0, 0), far)[front] for _ in range(200)])
    truth_n = 0.5 / np.cos(cfg.angles[front])
    truth_f = 3.0 / np.cos(cfg.angles[front])
    assert np.nanstd(rn - truth_n) == pytest.approx(0.01, rel=0.1)
    assert np.nanstd(rf - truth_f) == pytest.approx(0.03, rel=0.1)
    assert 0.005 < np.isnan(rn).mean() < 0.02
    # out of range: inf
    r = laser.scan((0, 0, 0), L.Scene(segments=L.rectangle_room(-4.5, -9, 9, 9)), noise=False)
    assert np.isinf(r[front]).all()


def test_scan_is_fast():
    laser = L.Laser()
    scene = L.Scene(
        circles=np.array([[0.6, 0.1], [0.7, -0.1]]),
        radii=np.full(2, 0.06),
        segments=L.rectangle_room(-3, -3, 3, 3),
    )
    laser.scan((1.5, 0, 0), scene)
    n = 300
    t0 = time.perf_counter()
    for _ in range(n):
        laser.scan((1.5, 0, 0), scene)
    per = (time.perf_counter() - t0) / n
    assert per < 2e-3  # target well under the 28 ms scan period; ~0.2-0.4 ms here


# ---- reference rollator ----


@pytest.mark.parametrize("step,ideal", [(0.2, 0.45), (0.5, 0.65), (0.7, 0.85), (0.9, 0.90)])
def test_reference_steady_separation_is_clipped_ideal(step, ideal):
    w = straight_walk(1.0, 6.0, heading=0.7)
    ref = R.reference_rollator(w.t, w.xy, w.vxy, step)
    assert ref.separation[-1] == pytest.approx(ideal, abs=1e-6)
    assert np.allclose(ref.bearing[-50:], 0.0, atol=1e-9)
    assert ref.v[-50:-2] == pytest.approx(1.0, abs=1e-6)
    assert np.allclose(ref.w[-50:-2], 0.0, atol=1e-9)
    # the rollator is ahead of the user along the walking direction
    d = ref.pose[-1, :2] - w.xy[-1]
    assert np.arctan2(d[1], d[0]) == pytest.approx(0.7)


#: The reference whose walking direction is the velocity's own (ReferenceConfig.walk_cutoff_hz 0): the
#: lag's arithmetic checked by hand against a known walking direction, free of the sway filter.
INSTANT = R.ReferenceConfig(walk_cutoff_hz=0.0)


def test_reference_walks_sway_free_by_default():
    assert R.ReferenceConfig().walk_cutoff_hz == R.SWAY_FREE_CUTOFF_HZ > 0


def test_reference_first_order_lag():
    w = straight_walk(1.0, 4.0)
    step = np.where(w.t < 1.0, 0.4, 0.6)  # the stride lengthens at t = 1 s
    ref = R.reference_rollator(w.t, w.xy, w.vxy, step, INSTANT)
    i = np.searchsorted(w.t, 1.0 + 0.3)  # one time constant later: 63 % of the way
    frac = (ref.separation[i] - 0.55) / (0.75 - 0.55)
    assert frac == pytest.approx(1 - np.exp(-(w.t[i] - w.t[np.searchsorted(w.t, 1.0)] + DT) / 0.3), abs=0.03)
    # a turn: the bearing lags behind the new walking direction, then returns to 0
    t = np.arange(0, 6, DT)
    th = np.where(t < 2, 0.0, np.minimum((t - 2) * 1.0, np.pi / 2))
    v = np.stack([np.cos(th), np.sin(th)], 1)
    xy = np.cumsum(v * DT, axis=0)
    ref = R.reference_rollator(t, xy, v, 0.5, INSTANT)
    assert np.max(np.abs(ref.bearing)) > 0.2 and abs(ref.bearing[-1]) < 1e-3


@pytest.mark.parametrize("omega", [0.5, -0.5])
def test_reference_bearing_in_a_turn_by_hand(omega):
    # 2 s straight along +x at 1 m/s, then a turn at `omega` rad/s (left for omega > 0)
    t = DT * np.arange(300)
    i0 = 70
    th = omega * DT * np.maximum(np.arange(len(t)) - i0, 0)
    v = np.stack([np.cos(th), np.sin(th)], 1)
    xy = np.cumsum(v * DT, axis=0)
    ref = R.reference_rollator(t, xy, v, 0.5, INSTANT)
    sep = 0.5 + 0.15  # step length + 0.15 m, inside [0.45, 0.90]
    assert np.allclose(ref.separation, sep)
    # straight: the rollator 0.65 m ahead of the CoM along +x, bearing 0
    assert np.allclose(ref.bearing[: i0 + 1], 0.0, atol=1e-12)
    assert np.allclose(ref.pose[: i0 + 1, :2] - xy[: i0 + 1], [sep, 0.0], atol=1e-12)
    # in the turn the rollator's direction psi lags the walking direction th by the first-order lag
    # (alpha = 1 - exp(-dt / 0.3 s)) of a ramp: th - psi after k steps = omega dt (1 - a)(1 - (1 - a)^k) / a
    a = 1 - np.exp(-DT / 0.3)
    k = np.arange(len(t) - i0)
    lag = omega * DT * (1 - a) * (1 - (1 - a) ** k) / a
    bearing = -lag  # psi - th: a left turn leaves the rollator to the right of the walking direction
    assert np.allclose(ref.bearing[i0:], bearing, atol=1e-9)
    assert np.sign(ref.bearing[-1]) == -np.sign(omega)
    assert abs(ref.bearing[-1]) == pytest.approx(abs(omega) * 0.3, rel=0.1)  # about omega tau
    # the rollator is `sep` from the CoM along the walking direction turned by the bearing ...
    psi = th[i0:] + bearing
    d = ref.pose[i0:, :2] - xy[i0:]
    assert np.allclose(d, sep * np.stack([np.cos(psi), np.sin(psi)], 1), atol=1e-9)
    # ... i.e. on the outside of the turn: to the right of a left-turning user, and the reverse
    lateral = -np.sin(th[i0:]) * d[:, 0] + np.cos(th[i0:]) * d[:, 1]
    assert np.all(np.sign(lateral[5:]) == -np.sign(omega))
    assert np.allclose(ref.pose[i0:, 2], psi)  # heading: walking direction + bearing


def test_reference_holds_the_walking_direction_below_min_speed():
    # 2 s at 1 m/s along +x, then standing, swaying sideways at 0.08 m/s (under the 0.1 m/s)
    t = DT * np.arange(200)
    v = np.where((t < 2.0)[:, None], [1.0, 0.0], [0.0, 0.08])
    xy = np.cumsum(v * DT, axis=0)
    ref = R.reference_rollator(t, xy, v, 0.5, INSTANT)
    assert np.allclose(ref.pose[:, 2], 0.0, atol=1e-12) and np.allclose(ref.bearing, 0.0, atol=1e-12)
    assert np.allclose(ref.pose[:, :2] - xy, [0.65, 0.0], atol=1e-12)  # still ahead along +x
    # the threshold is the config's: at 0.4 m/s a 0.3 m/s walk to the left is standing too
    v = np.where((t < 2.0)[:, None], [1.0, 0.0], [0.0, 0.3])
    xy = np.cumsum(v * DT, axis=0)
    ref = R.reference_rollator(t, xy, v, 0.5, R.ReferenceConfig(min_speed_mps=0.4, walk_cutoff_hz=0.0))
    assert np.allclose(ref.pose[:, 2], 0.0, atol=1e-12)
    ref = R.reference_rollator(t, xy, v, 0.5, INSTANT)  # walking at the default threshold: it turns
    assert ref.pose[-1, 2] == pytest.approx(np.pi / 2, abs=1e-3)


def test_sway_free_reference_turns_with_the_path_not_the_sway():
    """With ReferenceConfig.walk_cutoff_hz the walking direction is the progression: a slow walk (0.5
    m/s along +x) swaying 6 cm sideways once per stride (0.6 Hz), as the ataxic profile does, keeps
    the rollator ahead facing +x, where the velocity's own direction (+-0.42 rad) swings it +-0.28 rad;
    a real turn still turns it; a user who stops and sways in place does not."""
    sway_free = R.ReferenceConfig(walk_cutoff_hz=0.3)
    t = DT * np.arange(400)
    xy = np.stack([0.5 * t, 0.06 * np.sin(2 * np.pi * 0.6 * t)], 1)
    v = np.gradient(xy, DT, axis=0)
    inner = slice(40, -40)  # away from the ends, where a part of a sway cycle sets the direction (0.3 rad)
    ref = R.reference_rollator(t, xy, v, 0.4, sway_free)
    assert np.max(np.abs(ref.pose[inner, 2])) < 0.05 and np.max(np.abs(ref.w[inner])) < 0.2
    swayed = R.reference_rollator(t, xy, v, 0.4, INSTANT)
    assert np.max(np.abs(swayed.pose[inner, 2])) > 0.25 and np.max(np.abs(swayed.w[inner])) > 1.0
    # a quarter turn at 0.5 rad/s after 3 s, at 1 m/s
    th = np.clip((t - 3.0) * 0.5, 0.0, np.pi / 2)
    v = np.stack([np.cos(th), np.sin(th)], 1)
    ref = R.reference_rollator(t, np.cumsum(v * DT, axis=0), v, 0.5, sway_free)
    assert ref.pose[-1, 2] == pytest.approx(np.pi / 2, abs=1e-3) and abs(ref.bearing[-1]) < 1e-3
    assert np.max(np.abs(ref.bearing)) > 0.1  # the hands' lag in the turn
    # 2 s at 1 m/s, then standing and swaying sideways at 0.08 m/s (under min_speed_mps): the zero-phase
    # filter blends the sway into the last 0.6 s before the stop (0.08 rad), then the direction is held
    t = DT * np.arange(200)
    v = np.where((t < 2.0)[:, None], [1.0, 0.0], [0.0, 0.08])
    ref = R.reference_rollator(t, np.cumsum(v * DT, axis=0), v, 0.5, sway_free)
    assert np.all(np.abs(ref.pose[:, 2]) < 0.1) and np.allclose(ref.pose[150:, 2], ref.pose[-1, 2], atol=1e-3)


# ---- base ----


def test_base_acceleration_limits_and_arc():
    cfg = B.BaseConfig()
    s = B.BaseState()
    s = B.step(s, 5.0, 5.0, DT, cfg)
    assert s.v == pytest.approx(cfg.a_max_mps2 * DT) and s.w == pytest.approx(cfg.alpha_max_radps2 * DT)
    s = B.BaseState()
    for _ in range(200):
        s = B.step(s, 5.0, 0.0, DT, cfg)
    assert s.v == pytest.approx(cfg.v_max_mps)
    # a full circle at v = 1, w = 1 returns to the start
    s = B.BaseState(v=1.0, w=1.0)
    n = 1000
    for _ in range(n):
        s = B.integrate(s, 1.0, 1.0, 2 * np.pi / n)
    assert abs(s.x) < 1e-9 and abs(s.y) < 1e-9
    assert B.wheel_speeds(1.0, 1.0, cfg) == pytest.approx((1 - 0.275, 1 + 0.275))


def test_base_response_delays_the_command_then_lags_it():
    """BaseConfig's live response: a command takes effect cmd_delay_s into its step (the last one runs
    until then), the setpoint moves under the limits, the velocity follows it through a first-order lag."""
    fast = dict(a_max_mps2=1e4, alpha_max_radps2=1e4)  # the limits out of the way
    # delay alone: the first step covers v (dt - delay), the next ones v dt
    cfg = B.BaseConfig(cmd_delay_s=0.02, **fast)
    s = B.step(B.BaseState(), 1.0, 0.0, DT, cfg)
    sub = cfg.substep_s  # (the step integrates in substeps: a jump is placed to within one)
    assert s.x == pytest.approx(1.0 * (DT - 0.02), abs=sub) and s.v == pytest.approx(1.0)
    x0 = s.x
    s = B.step(s, 1.0, 0.0, DT, cfg)
    assert s.x - x0 == pytest.approx(1.0 * DT, abs=1e-9)
    # ... and a new command waits the delay too: braking to 0 still runs 20 ms at the old speed
    x0 = s.x
    s = B.step(s, 0.0, 0.0, DT, cfg)
    assert s.x - x0 == pytest.approx(0.02, abs=sub) and s.v == 0.0
    # lag alone: the turn rate closes on its command as 1 - exp(-t / tau)
    cfg = B.BaseConfig(response_tau_s=0.035, **fast)
    s = B.BaseState()
    for k in range(1, 6):
        s = B.step(s, 0.0, 0.8, DT, cfg)
        assert s.w == pytest.approx(0.8 * (1 - np.exp(-k * DT / 0.035)), rel=0.02)
    assert s.setpoint == pytest.approx((0.0, 0.8)) and s.command == (0.0, 0.8)
    # the limits act on the setpoint: with no lag, the speed ramps at a_max after the delay
    cfg = B.BaseConfig(cmd_delay_s=0.01)
    s = B.step(B.BaseState(), 1.0, 0.0, DT, cfg)
    assert s.v == pytest.approx(cfg.a_max_mps2 * (DT - 0.01), abs=1e-9)
    with pytest.raises(ValueError, match="cmd_delay_s"):
        B.step(B.BaseState(), 1.0, 0.0, DT, B.BaseConfig(cmd_delay_s=DT))


# ---- gait model and profiles ----


def test_gait_model_straight_walk():
    w = straight_walk(1.2, 20.0)
    u = U.user_from_trajectory(w)
    p = G.GaitParams()
    s = u.stride_lengths()
    assert np.allclose(s, 2 * p.step_length(1.2), atol=1e-6)
    # stance feet do not slip
    fv = np.linalg.norm(np.gradient(u.feet, DT, axis=0), axis=2)
    assert np.mean(fv < 0.02) > 0.5
    # heel strikes per second = cadence / 60 = v / L(v)
    rate = len(u.heel_strikes) / 20.0
    assert rate == pytest.approx(1.2 / p.step_length(1.2), rel=0.1)
    # feet either side of the CoM by about half the step width
    nrm = (u.feet[:, 0, 1] - u.feet[:, 1, 1]).mean()
    assert nrm == pytest.approx(p.step_width_m, abs=0.01)


def test_profiles_change_what_they_say(shared_data):
    from hilo.data.recordings import load_demo_walk

    tr = load_demo_walk()
    tr = Trajectory(t=tr.t[:1000], xy=tr.xy[:1000], vxy=tr.vxy[:1000], source=tr.source)
    users = {n: U.user_from_trajectory(tr, profile=P.ProfileConfig(name=n)) for n in P.PROFILES}
    normal = users["normal"]
    sp = {n: np.mean(np.hypot(*u.com_v.T)) for n, u in users.items()}
    st = {n: np.mean(u.stride_lengths()) for n, u in users.items()}
    # slow: slower by the factor, shorter strides, same path
    assert sp["slow"] == pytest.approx(0.55 * sp["normal"], rel=0.03)
    assert st["slow"] < 0.8 * st["normal"]
    assert np.allclose(users["slow"].com[-1], normal.com[-1], atol=0.05)
    # ataxic: lateral excursions off the original path, irregular stride times
    from scipy.spatial import cKDTree

    dev_a = cKDTree(normal.com).query(users["ataxic"].com)[0]
    assert np.sqrt(np.mean(dev_a**2)) > 0.04

    def cv(u):
        ts = np.array([h.t for h in u.heel_strikes if h.leg == 0])
        d = np.diff(ts)
        return d.std() / d.mean()

    # on a steady walk stride times are regular; the ataxic profile makes them irregular
    steady = straight_walk(1.0, 40.0)
    cv_n = cv(U.user_from_trajectory(steady, profile=P.ProfileConfig(name="normal")))
    cv_a = cv(U.user_from_trajectory(steady, profile=P.ProfileConfig(name="ataxic")))
    assert cv_n < 0.02 and cv_a > 0.06

    # freezing: standstills of at least a second that the normal walk does not have
    def stops(u):
        still = np.hypot(*u.com_v.T) < 0.02
        runs = np.diff(np.concatenate([[0], still.astype(int), [0]]))
        return np.sum((np.flatnonzero(runs == -1) - np.flatnonzero(runs == 1)) * DT >= 1.0)

    assert stops(normal) == 0 and stops(users["freezing"]) >= 1
    assert len(users["freezing"].meta["freezes_s"]) >= 1
    assert np.allclose(users["freezing"].com[-1], normal.com[-1], atol=0.05)


def test_gait_fit_on_mocap_matches_defaults(shared_data):
    from hilo.data import c3d

    trials = [c3d.resample_legs(tr) for tr in c3d.load_all() if tr.has_legs]
    p = G.fit_gait(trials)
    d = G.GaitParams()
    assert p.fit["n_strides"] >= 40 and p.fit["step_length_r2"] > 0.5
    assert p.step_len_a_m == pytest.approx(d.step_len_a_m, abs=0.005)
    assert p.step_len_b_s == pytest.approx(d.step_len_b_s, abs=0.005)
    assert p.step_width_m == pytest.approx(d.step_width_m, abs=0.005)
    assert p.stance_frac == pytest.approx(d.stance_frac, abs=0.01)
    assert np.allclose(p.swing_profile, d.swing_profile, atol=0.002)
    assert np.allclose(p.shin_offset_stride, d.shin_offset_stride, atol=0.002)
    # the healthy-adult ranges: stride 1.0-1.6 m, stance 55-70 %
    assert 1.0 < p.fit["stride_length_mean_m"] < 1.6 and 0.55 < p.stance_frac < 0.7


# ---- the world ----


def test_world_reference_base_sees_the_legs(shared_data):
    from hilo.data import c3d

    lt = c3d.resample_legs(c3d.load_trial(c3d.data_path("walking", "c3d", "sample_32", "vicon_zerowire.c3d")))
    user = U.user_from_leg_trial(lt)
    assert user.legs_from == "markers" and np.all(
        (user.stride_lengths() > 0.9) & (user.stride_lengths() < 1.6)
    )
    world = WalkerWorld(user, base="reference")
    ticks = world.run()
    assert len(ticks) == len(user.t)
    cfg = world.laser.cfg
    hits = 0
    for tk in ticks[::5]:
        assert np.allclose(tk.truth.robot_pose, tk.truth.reference_pose)
        lx, ly, lth = world.laser.pose_in_world(tk.truth.robot_pose)
        for leg in tk.truth.legs:
            d = leg - [lx, ly]
            a = (np.arctan2(d[1], d[0]) - lth + np.pi) % (2 * np.pi) - np.pi
            i = int(round((a - cfg.angle_min) / cfg.angle_increment))
            r = tk.scan.ranges[max(0, i - 1) : i + 2]
            expect = np.linalg.norm(d) - world.cfg.leg_radius_m
            # the near side of this leg, or the other leg in front of it
            if np.any(np.abs(r - expect) < 0.04):
                hits += 1
            else:
                assert np.nanmin(r) < expect
    assert hits > 0.7 * 2 * len(ticks[::5])
    assert sum(len(tk.truth.heel_strikes) for tk in ticks) == len(user.heel_strikes)


def test_world_unicycle_and_external_bases():
    u = U.user_from_trajectory(straight_walk(1.0, 3.0))
    w = WalkerWorld(u, base="unicycle")
    first = w.step((0.0, 0.0)).truth
    p0, p0v = first.robot_pose, first.robot_vw[0]
    for _ in range(20):
        tk = w.step((0.0, 0.0))
    # started with the reference's speed, braking at the acceleration limit
    a = w.cfg.base.a_max_mps2
    assert tk.truth.robot_vw[0] == pytest.approx(p0v - 20 * a * DT) and tk.truth.robot_pose[0] > p0[0]
    w = WalkerWorld(u, base="external")
    with pytest.raises(ValueError):
        w.step()
    assert np.allclose(w.step(pose=(5.0, 0.0, np.pi)).truth.robot_pose, [5.0, 0.0, np.pi])


def test_demo_recording_and_plot(shared_data, tmp_path):
    from hilo.algorithms.walker_world.plot import plot_walk
    from hilo.data.recordings import load_demo_walk

    tr = load_demo_walk()
    assert tr.duration_s >= 30 and "MIT" in tr.meta["licence"] and "students001" in tr.meta["source"]
    assert np.allclose(np.diff(tr.t), DT, atol=1e-4) and 0.6 < np.median(tr.speed) < 1.4
    u = U.user_from_trajectory(tr)
    out = plot_walk(tmp_path / "walk.png", u, R.reference_for_user(u))
    assert out.stat().st_size > 10_000


@pytest.mark.parametrize("profile", ["normal", "slow", "ataxic", "freezing"])
def test_sim_walker_plays_a_mocap_trial_under_every_profile(shared_data, profile):
    """`hilo sim walker --set trajectory="walking:<trial>"`: the C3D stem or the pelvis CSV's name; normal
    plays the trial's own legs, the other profiles transform its pelvis path (they crashed: the C3D stem
    was looked up among the CSV names)."""
    from hilo.algorithms.walker_world.profiles import ProfileConfig
    from hilo.sim.walker import load_user

    a = load_user("walking:vicon_zerowire", ProfileConfig(name=profile))
    b = load_user("walking:sample_32__vicon_zerowire", ProfileConfig(name=profile))
    assert len(a.t) > 50 and np.array_equal(a.com, b.com) and np.all(np.isfinite(a.com))
    with pytest.raises(ValueError, match="no walking trial"):
        load_user("walking:no_such_trial", ProfileConfig(name=profile))


def test_demo_refuses_clearly_without_its_weights(tmp_path, monkeypatch, capsys):
    """`make demo` without the trained weights: it names what is missing and how to make it, and
    launches nothing (it used to start the walk, whose planner then failed)."""
    from hilo.tools import demo

    assert demo.missing_weights() == []  # the committed weights
    planner = tmp_path / "planner.toml"
    planner.write_text(f'robot = "walker1"\nweights_dir = "{tmp_path / "none"}"\n')
    bad = demo.missing_weights(planner_config=planner)
    assert len(bad) == 1 and "policy" in bad[0] and "hilo train policy" in bad[0]
    altered = tmp_path / "altered"
    altered.mkdir()
    src = demo.REPO_ROOT / "services" / "hilo" / "planner" / "weights"
    (altered / "policy.json").write_text((src / "policy.json").read_text())
    (altered / "policy.safetensors").write_bytes(b"\x00" + (src / "policy.safetensors").read_bytes()[1:])
    planner.write_text(f'robot = "walker1"\nweights_dir = "{altered}"\n')
    assert "sha256" in demo.missing_weights(planner_config=planner)[0]

    def no_launch(*a, **k):
        raise AssertionError("launched without weights")

    monkeypatch.setattr(demo, "missing_weights", lambda: bad)
    monkeypatch.setattr(demo.subprocess, "run", no_launch)
    assert demo.main(["--out", str(tmp_path / "out")]) == 2
    assert "hilo train policy" in capsys.readouterr().err


def test_walk_summary_scores_the_walk_itself_not_the_standing_before_or_after():
    """Before the walk the user stands while the services come up (robot and reference both at the
    start: perfect following that is no following); after it, the robot runs on past a reference that
    has nothing left to follow (`walk_ended`): neither is scored."""
    from hilo.core import messages as m
    from hilo.evaluation.walk_summary import WalkRun, summarise

    run = WalkRun()
    for k in range(25):  # standing 0-4, walking 5-14 (the robot 0.1 m off the reference), ended 15-24
        t = m.SimTruth(walk_ended=k >= 15)
        t.header.source_stamp_ns = k + 1
        x = 0.1 * min(max(k - 4, 0), 10)
        t.reference_rollator.x = x
        t.robot.x = x + (0.1 if 5 <= k < 15 else 0.0) + (0.1 * (k - 14) if k >= 15 else 0.0)
        t.reference_coupling.separation = 0.6
        t.user_com.x = x - 0.6
        t.user_com.y = 0.0
        run.truth.append(t)
        h = m.HumanState()
        h.header.source_stamp_ns = k + 1
        h.com.x = t.user_com.x - t.robot.x  # the user seen from the robot, its (identity) odometry frame
        run.human.append(h)
    metrics, series = summarise(run)
    assert metrics["following"]["position_rmse_m"] == pytest.approx(0.1, abs=1e-12)
    assert metrics["following"]["separation_rmse_m"] == pytest.approx(0.1, abs=1e-12)
    assert metrics["tracking"]["scans_count"] == metrics["tracking"]["estimates_count"] == 10
    assert metrics["tracking"]["com_rmse_m"] == pytest.approx(0.0, abs=1e-9)
    assert len(series["robot"]) == 10


@pytest.mark.parametrize("profile", ["slow", "ataxic", "freezing"])
def test_sim_walker_plays_a_mocap_trial_on_the_scan_grid(shared_data, profile):
    """A profile transforms the trial's pelvis resampled onto the laser's grid (the native 100-240 Hz
    samples were played one per 28 ms scan: the user walked 1.4-6.7 times too slowly)."""
    from hilo.data import walking
    from hilo.sim.walker import load_user

    pelvis = walking.load_pelvis("sample_32__vicon_zerowire", resampled=True)
    u = load_user("walking:vicon_zerowire", P.ProfileConfig(name=profile))
    assert np.allclose(np.diff(u.t), DT, atol=1e-9)
    # the velocities are those of the positions as played, one sample per scan
    assert np.allclose(np.gradient(u.com, DT, axis=0)[5:-5], u.com_v[5:-5], atol=0.05)
    if profile == "slow":
        assert u.t[-1] == pytest.approx(pelvis.t[-1] / 0.55, abs=2 * DT)
        assert np.mean(np.hypot(*u.com_v.T)) == pytest.approx(0.55 * np.mean(pelvis.speed), rel=0.03)


def _csv_walk(path, dt, columns=5, speed=1.0, dur=12.0):
    t = np.arange(0, dur, dt)
    rows = [t, speed * t, 0 * t] + ([speed + 0 * t, 0 * t] if columns == 5 else [])
    np.savetxt(path, np.column_stack(rows), fmt="%.4f", delimiter=",")
    return path


def _sim(**kw):
    from support import StandInBus

    from hilo.sim.walker import SimWalker, SimWalkerConfig

    svc = SimWalker(SimWalkerConfig(start_delay_s=0, **kw), StandInBus("sim"))
    svc.start()
    return svc


def _wall_speed(svc) -> float:
    """The user's speed in wall-clock time: the distance per tick over the tick's period."""
    u = svc.user
    step = np.linalg.norm(np.diff(u.com, axis=0), axis=1)[len(u.t) // 2 :]
    return float(np.median(step) / svc.tick_period_s)


@pytest.mark.parametrize("dt", [0.1, DT])
@pytest.mark.parametrize("columns", [3, 5])
@pytest.mark.parametrize("ramp", [0.0, 5.0])
def test_sim_walker_plays_a_csv_at_its_own_speed(tmp_path, dt, columns, ramp):
    """`csv:<path>` at any rate plays on the scan grid at the file's own speed (a 10 Hz file played one
    sample per 28 ms scan, 3.6 times too fast); a t,x,y file gets velocities (without a start ramp it
    crashed with IndexError)."""
    path = _csv_walk(tmp_path / "walk.csv", dt, columns)
    svc = _sim(trajectory=f"csv:{path}", start_ramp_s=ramp)
    u = svc.user
    assert np.allclose(np.diff(u.t), DT, atol=1e-9) and u.t[0] == 0
    assert _wall_speed(svc) == pytest.approx(1.0, rel=0.01)
    assert np.allclose(u.com_v[len(u.t) // 2 : -5], [1.0, 0.0], atol=0.01)


def test_sim_walker_plays_the_demo_on_another_scan_time():
    from hilo.algorithms.walker_world.laser import LaserConfig
    from hilo.algorithms.walker_world.world import WorldConfig

    base = _sim()
    slow = _sim(world=WorldConfig(laser=LaserConfig(scan_time_s=0.05)))
    assert np.allclose(np.diff(slow.user.t), 0.05, atol=1e-9) and slow.tick_period_s == 0.05
    assert _wall_speed(slow) == pytest.approx(_wall_speed(base), rel=0.05)
    assert slow.user.t[-1] == pytest.approx(base.user.t[-1], abs=0.05)


def test_sim_walker_refuses_a_user_off_the_scan_grid(monkeypatch, capsys):
    """Whatever the trajectory, the world plays one sample per scan: a user sampled at another period
    stops the simulator at start, saying so (exit 2, a bad configuration)."""
    from hilo.sim import walker

    user = U.user_from_trajectory(straight_walk(1.0, 5.0))
    user.t = user.t * (0.05 / DT)
    monkeypatch.setattr(walker, "load_user", lambda *a, **k: user)
    with pytest.raises(SystemExit) as e:
        _sim()
    assert e.value.code == 2 and "scan_time_s" in capsys.readouterr().err


@pytest.mark.parametrize(
    "kw, says",
    [
        ({"base": "can", "at_end": "loop"}, "loop"),
        ({"base": "wheels"}, "base must be"),
        ({"at_end": "again"}, "at_end must be"),
        ({"trajectory": "nonexistent"}, "trajectory 'nonexistent': expected demo"),  # was a traceback, exit 1
        ({"trajectory": "csv:/nonexistent.csv"}, "trajectory 'csv:/nonexistent.csv'"),
    ],
)
def test_sim_walker_refuses_settings_it_cannot_play(kw, says, capsys):
    """at_end "loop" with base "can" restarted the user 9.5 m from a base that stays where the walk ended
    (it moves only as drive commands it): refused at start, as a bad base or at_end is (exit 2)."""
    with pytest.raises(SystemExit) as e:
        _sim(**kw)
    assert e.value.code == 2 and says in capsys.readouterr().err


def test_sim_walker_keeps_the_traceback_of_a_bug_inside_its_world(monkeypatch):
    """Only a trajectory named wrong or a file absent or unreadable is a configuration error (exit 2,
    one line, not restarted by the launcher): a ValueError from inside the gait is a bug."""
    from hilo.algorithms.walker_world import user as user_mod

    def broken(*a, **k):
        raise ValueError("operands could not be broadcast together")

    monkeypatch.setattr(user_mod, "user_from_trajectory", broken)
    monkeypatch.setattr("hilo.sim.walker.user_from_trajectory", broken)
    with pytest.raises(ValueError, match="broadcast"):
        _sim()


@pytest.mark.parametrize(
    "rows",
    [
        "0.0,0.0,0.0\n",  # one row: fewer than 4 samples
        "# t,x,y\n",  # no rows
        "0.0,0.0,0.0\n0.1,0.1,0.0\n0.1,0.2,0.0\n0.2,0.3,0.0\n0.3,0.4,0.0\n",  # a stamp twice
        "0.3,0.0,0.0\n0.2,0.1,0.0\n0.1,0.2,0.0\n0.0,0.3,0.0\n",  # time reversed
        "0.0,0.0\n0.1,0.1\n0.2,0.2\n0.3,0.3\n0.4,0.4\n",  # t,x only
    ],
)
def test_a_csv_that_holds_no_walk_is_a_configuration_error(rows, tmp_path, capsys):
    """Found by resampling it, these raised a ValueError's traceback (exit 1, restarted by the launcher)."""
    f = tmp_path / "walk.csv"
    f.write_text(rows)
    with pytest.raises(SystemExit) as e:
        _sim(trajectory=f"csv:{f}", start_ramp_s=0.0)
    assert e.value.code == 2 and "not a t,x,y" in capsys.readouterr().err


def test_an_on_grid_csv_with_a_gap_is_bridged_as_one_off_the_grid(tmp_path):
    """A 28 ms file with a NaN row was kept as it was, gap and all: `cannot convert float NaN to integer`
    as a configuration error; off the grid such a gap is bridged by the resampling."""
    from hilo.data.trajectory import Trajectory, to_grid

    t = 0.028 * np.arange(200)
    xy = np.c_[0.8 * t, np.zeros_like(t)]
    xy[50] = np.nan
    out = to_grid(Trajectory(t=t, xy=xy), 0.028)
    assert np.isfinite(out.xy).all() and np.isfinite(out.vxy).all()
    assert out.t[-1] == pytest.approx(t[-1], abs=0.03)


def test_current_step_length_is_the_latest_stride_and_computed_once_per_walk(monkeypatch):
    """Half the latest completed stride per sample (of strikes at one time the last listed), as the
    loop over every strike said; and the simulator's truth takes it from the reference, made once for
    the walk (recomputed per tick over samples x strikes it cost 25 ms a tick on a 15 min walk)."""
    from hilo.sim.messages import truth_message

    u = U.user_from_trajectory(straight_walk(1.0, 6.0))
    h0 = next(h for h in u.heel_strikes if h.stride_length_m is not None)
    u.heel_strikes.insert(0, U.HeelStrike(h0.t, 1 - h0.leg, h0.xy, 0.5))  # a tie, listed first
    u.heel_strikes.append(U.HeelStrike(u.t[3], 0, h0.xy, None))  # a first strike: no stride

    def by_loop(default):
        out = np.full(len(u.t), float(default))
        for h in sorted((h for h in u.heel_strikes if h.stride_length_m is not None), key=lambda h: h.t):
            out[u.t >= h.t] = h.stride_length_m / 2
        return out

    got = u.current_step_length(0.35)
    assert np.array_equal(got, by_loop(0.35)) and got[0] == 0.35 and len(set(got)) > 2
    empty = U.UserMotion(u.t, u.com, u.com_v, u.heading, u.legs, u.feet, [], "gait_model")
    assert np.array_equal(empty.current_step_length(0.3), np.full(len(u.t), 0.3))

    world = WalkerWorld(u, base="reference")
    calls = []
    monkeypatch.setattr(u, "current_step_length", lambda d: calls.append(d) or by_loop(d))
    for _ in range(len(u.t)):
        tk = world.step()
        truth = truth_message(tk, world, "synthetic", "normal")
        assert truth.stride_length == pytest.approx(2 * got[tk.k])
    assert calls == []


def _ataxic_lateral(walk, seed):
    """The ataxic profile's lateral offset of a walk along x, its stride-locked sway switched off."""
    cfg = P.ProfileConfig(name="ataxic", seed=seed)
    cfg.ataxic.sway_amp_m = 0.0
    out, _ = P.apply_profile(walk, cfg)
    return out.t, out.xy[:, 1]


def test_ataxic_wander_is_stationary_from_the_start_and_bounded_on_short_walks():
    """The wander's sd is `wander_sd_m` from the walk's first sample on, and a short walk is not blown
    up: scaled by a short draw's sample sd after a low-pass started on one raw noise value, it was 0.72 m
    off at p95 in the first 0.5 s (sd 0.08 m) and 48 m off on a 12-sample walk."""
    sd = P.AtaxicConfig().wander_sd_m
    walk = straight_walk(1.0, 30.0)
    lat = np.array([_ataxic_lateral(walk, s)[1] for s in range(60)])
    t = _ataxic_lateral(walk, 0)[0]
    start, middle = lat[:, t < 0.5], lat[:, (t > 10) & (t < 20)]
    assert np.sqrt(np.mean(start**2)) == pytest.approx(sd, rel=0.35)
    assert np.sqrt(np.mean(middle**2)) == pytest.approx(sd, rel=0.35)
    assert np.percentile(np.abs(start), 95) < 2.5 * sd
    assert np.allclose(lat.mean(axis=1), 0.0, atol=1e-9)  # no offset off the walked line on average
    for n in (2, 5, 12, 100):
        short = Trajectory(t=walk.t[:n], xy=walk.xy[:n], vxy=walk.vxy[:n])
        assert all(np.abs(_ataxic_lateral(short, s)[1]).max() < 3 * sd for s in range(20))


def test_freezing_without_freezes_is_the_slower_gait_alone():
    """freeze_rate_per_s = 0 means no freezes (it crashed with ZeroDivisionError)."""
    cfg = P.ProfileConfig(name="freezing", freezing=P.FreezingConfig(freeze_rate_per_s=0.0))
    u = U.user_from_trajectory(straight_walk(1.0, 10.0), profile=cfg)
    assert u.meta["freezes_s"] == [] and u.t[-1] == pytest.approx(10.0 / 0.7, abs=0.1)
    assert np.hypot(*u.com_v[20:-20].T).min() == pytest.approx(0.7, abs=0.01)


def test_freezing_shortens_the_strides_before_a_freeze():
    """Festination, as the profile says: over `festination_s` before a freeze the steps shorten to
    `festination_step_scale` of the profile's (the strides before a freeze were as long as any)."""
    walk = straight_walk(1.2, 40.0)
    on = U.user_from_trajectory(walk, profile=P.ProfileConfig(name="freezing"))
    off_cfg = P.ProfileConfig(name="freezing")
    off_cfg.freezing.festination_s = 0.0
    off = U.user_from_trajectory(walk, profile=off_cfg)
    c = P.FreezingConfig()
    freezes = on.meta["freezes_s"]
    assert len(freezes) >= 2 and freezes == off.meta["freezes_s"] and np.array_equal(on.com, off.com)

    def strides(u, lo, hi):  # of strides that end (heel strike) in [a0 - hi, a0 - lo] before a freeze
        return [
            h.stride_length_m
            for h in u.heel_strikes
            if h.stride_length_m is not None
            and any(a - c.ramp_s - hi <= h.t <= a - c.ramp_s - lo for a, _ in freezes)
        ]

    last_on, last_off = strides(on, 0.0, 0.5), strides(off, 0.0, 0.5)
    assert len(last_on) >= 2 and np.mean(last_on) < 0.8 * np.mean(last_off)
    # well before the window: unchanged
    assert np.mean(strides(on, 2.5, 4.0)) == pytest.approx(np.mean(strides(off, 2.5, 4.0)), rel=0.02)


@pytest.mark.parametrize("profile", ["slow", "ataxic", "freezing"])
def test_profiles_play_a_path_whose_clock_does_not_start_at_zero(profile):
    """A profile plays the path from its first sample: on a clock from 10 s the time warp ran its
    progress from 0 and began 10 m before the path (spline extrapolation), playing it 10 s too long."""
    walk = straight_walk(1.0, 8.0)
    late = Trajectory(t=walk.t + 10.0, xy=walk.xy, vxy=walk.vxy, source="synthetic")
    cfg = P.ProfileConfig(name=profile)
    a, _ = P.apply_profile(walk, cfg)
    b, _ = P.apply_profile(late, cfg)
    assert b.t[0] == 0 and np.allclose(b.t, a.t) and np.allclose(b.xy, a.xy)
    assert np.allclose(b.xy[0], walk.xy[0], atol=0.2) and np.allclose(b.xy[-1], walk.xy[-1], atol=0.2)
    sped = P.start_from_standstill(late, 0.0)  # no ramp: the path as it is, through the profile
    assert np.allclose(P.apply_profile(sped, cfg)[0].xy, a.xy)


def _ataxic(walk, **ataxic):
    """The ataxic profile of `walk` with `ataxic` settings overridden, and its legs."""
    cfg = P.ProfileConfig(name="ataxic")
    for k, v in ataxic.items():
        setattr(cfg.ataxic, k, v)
    out, var = P.apply_profile(walk, cfg)
    return out, G.generate_legs(out.t, out.xy, out.vxy, G.GaitParams(), var, np.random.default_rng(0))


def test_ataxic_sway_is_locked_to_the_legs_stance():
    """The sway follows the legs' own stride phase, irregular strides included: over a minute's walk
    (along x, wander off) the CoM is over the left foot whenever the left alone is in stance, over the
    right whenever the right alone is, and on the walked line at every heel strike. It ran on a phase
    of its own from the mean cadence and drifted out of step by -0.11..+0.74 strides over 53 s (the
    CoM swayed towards the swing foot for half a minute on end)."""
    amp = P.AtaxicConfig().sway_amp_m
    out, g = _ataxic(straight_walk(1.0, 60.0), wander_sd_m=0.0)
    lat = out.xy[:, 1]  # left of the walking direction (+x)
    st = G.GaitParams().stance_frac
    f_l, f_r = g.phase[:, 0] % 1, g.phase[:, 1] % 1
    left_only = (f_l < st) & (f_r >= st)
    right_only = (f_r < st) & (f_l >= st)
    assert left_only.sum() > 500 and right_only.sum() > 500
    # single support runs from the other foot's toe-off to its strike, where the CoM crosses the line
    assert np.all(lat[left_only] > -0.002) and np.all(lat[right_only] < 0.002)
    assert np.mean(lat[left_only]) > 0.6 * amp and np.mean(lat[right_only]) < -0.6 * amp
    assert np.abs(lat).max() == pytest.approx(amp, abs=0.002)
    for leg in range(2):
        hs_t = g.heel_strikes[leg][0]
        assert len(hs_t) > 40 and np.all(np.abs(np.interp(hs_t, out.t, lat)) < 0.004)


def test_ataxic_first_and_last_footholds_lie_on_the_walk_too():
    """Footholds before the walk's first sample and after its last are extrapolated from one state:
    taken from the swayed CoM, the first stride's feet stood sway_amp_m (6 cm) off the walk line."""
    quiet = P.ProfileConfig(name="ataxic")
    a = quiet.ataxic
    a.wander_sd_m = a.stride_time_cv = a.step_length_sd_m = a.step_width_sd_m = 0.0
    out, var = P.apply_profile(straight_walk(1.0, 20.0), quiet)
    assert abs(out.xy[0, 1]) > 0.05  # the CoM starts swayed
    g = G.generate_legs(out.t, out.xy, out.vxy, G.GaitParams(), var, np.random.default_rng(0))
    half = G.GaitParams().step_width_m * a.step_width_scale / 2
    for k in (0, -1):
        assert g.foot[k, :, 1] == pytest.approx([half, -half], abs=1e-6)


def test_ataxic_feet_are_placed_along_the_walking_direction(shared_data):
    """With its noise off the ataxic user's step width is the configured one (1.6 times the fitted)
    and the feet never cross, on a straight walk and on the demo walk's curves: the feet were placed
    along the swayed CoM's heading, 16 deg p50 / 26 deg p95 off the walk, step widths IQR
    0.032-0.339 m for 0.213 expected, the left foot right of the right 5.3 % of the time."""
    from hilo.data.recordings import load_demo_walk

    w = G.GaitParams().step_width_m * P.AtaxicConfig().step_width_scale
    quiet = P.ProfileConfig(name="ataxic")
    a = quiet.ataxic
    a.wander_sd_m = a.stride_time_cv = a.step_length_sd_m = a.step_width_sd_m = 0.0
    for walk, tol in (
        (straight_walk(1.0, 30.0), 0.002),
        (P.start_from_standstill(load_demo_walk(), 5.0), 0.02),
    ):
        u = U.user_from_trajectory(walk, profile=quiet)
        wd = R.walking_direction(u.t, u.com_v)
        n = np.stack([-np.sin(wd), np.cos(wd)], 1)
        hs = u.heel_strikes
        widths = []
        for h0, h1 in zip(hs[:-1], hs[1:], strict=False):
            k = np.searchsorted(u.t, 0.5 * (h0.t + h1.t))
            if h0.leg != h1.leg and np.hypot(*u.com_v[k]) > 0.3:
                widths.append(abs((h1.xy - h0.xy) @ n[k]))
        widths = np.array(widths)
        assert len(widths) > 40
        assert np.median(widths) == pytest.approx(w, abs=tol)
        assert np.percentile(widths, 75) - np.percentile(widths, 25) < 2 * tol
        for pts in (u.feet, u.legs):  # left of the right foot, across the walk, all the time
            assert np.min(np.sum((pts[:, 0] - pts[:, 1]) * n, axis=1)) > 0.05


def _curving_walk():
    t = np.arange(0, 25, DT)
    th = 0.6 * np.sin(0.25 * t)
    v = np.stack([np.cos(th), np.sin(th)], 1) * (1.0 + 0.2 * np.sin(0.7 * t))[:, None]
    return Trajectory(t=t, xy=np.cumsum(v * DT, axis=0), vxy=v, source="synthetic")


def _fingerprint(u):
    hs = np.array([[h.t, h.leg, *h.xy] for h in u.heel_strikes])
    return [
        len(u.t),
        len(hs),
        *u.com.sum(0),
        *u.legs.reshape(-1, 4).sum(0),
        *u.feet.reshape(-1, 4).sum(0),
        float((u.legs**2).sum()),
        *hs.sum(0),
    ]


#: `_fingerprint` of each profile's user on `_curving_walk` and on the mocap trial vicon_zerowire, as
#: the gait model and profiles gave them before the ataxic sway was locked to the legs' phase
UNCHANGED_PROFILES = {
    "normal": (
        [893.0, 44.0, 10493.1009865, 2083.59656316, 10469.4196877, 2137.72819081, 10471.029924, 2029.64823397]
        + [10378.573064, 2137.79476366, 10380.0001077, 2029.66298158, 337338.221697, 541.032618525, 22.0]
        + [518.424440381, 103.507722439],
        [109.0, 5.0, 55.3062174266, 23.3460857524, 47.8355036973, 12.2050310989, 47.9874226246, 34.5354373658]
        + [
            66.6751768432,
            15.578718348,
            70.4707551519,
            28.3799003116,
            213.112739104,
            7.392,
            2.0,
            1.66192902378,
        ]
        + [0.932109278324],
    ),
    "slow": (
        [
            1622.0,
            80.0,
            19050.0832742,
            3788.4129876,
            19026.4321503,
            3886.93616052,
            19027.7729767,
            3689.76352872,
        ]
        + [18933.8144355, 3886.87442383, 18935.9851566, 3690.10523916, 612885.277718, 1811.94069003, 40.0]
        + [946.815736618, 185.091100343],
        [197.0, 9.0, 100.559468534, 42.2281836651, 103.817439843, 29.3079921611, 102.703209248, 55.3068735959]
        + [116.256223636, 29.7714366237, 114.373269965, 55.6435808525, 419.249787397, 23.9739396222, 5.0]
        + [3.89691104208, 1.97615611256],
    ),
    "freezing": (
        [
            1613.0,
            81.0,
            18741.9385659,
            4101.92799229,
            18721.7900252,
            4195.25368665,
            18712.2430526,
            4008.20209059,
        ]
        + [18644.5209861, 4194.67052388, 18633.1793721, 4009.72388605, 585723.44039, 1805.43145867, 41.0]
        + [941.475408961, 194.130934179],
        [155.0, 9.0, 79.1081926923, 33.2223423382, 83.6013271413, 23.105518148, 79.2776908598, 43.1754517461]
        + [94.0940980866, 23.4762026496, 89.0262888113, 43.4542745005, 329.5139763, 20.0675944926, 5.0]
        + [2.94838315932, 1.92475139144],
    ),
}


@pytest.mark.parametrize("profile", sorted(UNCHANGED_PROFILES))
def test_profiles_other_than_ataxic_are_unchanged_by_the_sway_lock(shared_data, profile):
    """The normal, slow and freezing users (CoM, legs, feet, heel strikes) are those of before the
    ataxic sway was locked to the legs' phase (their arrays compared equal bit for bit then; here
    to 1e-9)."""
    from hilo.sim.walker import load_user

    synthetic, trial = UNCHANGED_PROFILES[profile]
    u = U.user_from_trajectory(_curving_walk(), profile=P.ProfileConfig(name=profile))
    assert _fingerprint(u) == pytest.approx(synthetic, rel=1e-9)
    u = load_user("walking:vicon_zerowire", P.ProfileConfig(name=profile))
    assert _fingerprint(u) == pytest.approx(trial, rel=1e-9)
