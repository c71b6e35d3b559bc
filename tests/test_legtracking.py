"""Leg tracking on synthetic geometry: segmentation, classification, tracking, bad scans, gait."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hilo.algorithms.legtracking import (
    LegClassifier,
    PersonTracker,
    ScanGeometry,
    ScanProjector,
    SegmentationConfig,
    TrackerConfig,
    segment_scan,
)
from hilo.algorithms.legtracking.synth import (
    WalkParams,
    raycast_circles,
    strike_times,
    to_sensor,
    walking_legs,
)

REAL = ScanGeometry(angle_min=-0.6013, angle_increment=0.0061359, n_beams=245, range_min=0.02, range_max=5.6)
HOKUYO = ScanGeometry.hokuyo_ubg04lx()
R_LEG = 0.06


def segments(geom, ranges):
    b, r, p = ScanProjector(geom).project(ranges)
    return segment_scan(b, r, p, geom.angle_increment, SegmentationConfig(), ranges)


def legs_at(geom, centres, noise=0.005, seed=0, extra=()):
    c = (
        np.vstack([np.atleast_2d(centres), *[np.atleast_2d(e) for e in extra]])
        if extra
        else np.atleast_2d(centres)
    )
    return raycast_circles(geom, c, R_LEG, noise, np.random.default_rng(seed))


@pytest.mark.parametrize("geom,dist", [(REAL, 1.7), (HOKUYO, 0.6), (HOKUYO, 1.0)])
def test_two_circles_give_two_leg_segments(geom, dist):
    centres = np.array([[dist, 0.15], [dist, -0.15]])  # a stance 0.3 m wide
    seg = segments(geom, legs_at(geom, centres))
    assert len(seg) == 2
    prob = LegClassifier()(seg)
    assert (prob > 0.5).all(), prob
    # The returns lie on the near side: centroids are in front of the centres by less than a radius.
    order = np.argsort(-seg.centroid[:, 1])
    d = seg.centroid[order] - centres
    assert np.all(np.abs(d[:, 1]) < 0.02)
    assert np.all((d[:, 0] < 0) & (d[:, 0] > -R_LEG))
    # The circle fit recovers the leg.
    assert np.allclose(seg.circle_radius, R_LEG, atol=0.02)


def test_nan_beams_are_no_returns_not_splits():
    centres = np.array([[0.8, 0.15], [0.8, -0.15]])
    r = legs_at(HOKUYO, centres)
    hit = np.flatnonzero(np.isfinite(r))
    r[hit[::7]] = np.nan  # beams without return inside the legs
    r[::50] = np.nan
    seg = segments(HOKUYO, r)
    assert len(seg) == 2
    assert (LegClassifier()(seg) > 0.5).all()


def test_a_wall_is_not_a_leg():
    # A straight wall 1.5 m ahead, 0.6 m wide: one segment, low leg probability.
    a = HOKUYO.angles
    r = np.full(a.size, np.inf)
    ys = 1.5 * np.tan(a)
    m = (np.abs(a) < math.pi / 2) & (np.abs(ys) < 0.3)
    r[m] = 1.5 / np.cos(a[m])
    seg = segments(HOKUYO, r)
    assert len(seg) == 1
    assert LegClassifier()(seg)[0] < 0.3


def run_static(tracker, centres_fn, n, t0=0.0, dt=0.028, seed=0):
    out = []
    for k in range(n):
        c = centres_fn(k)
        r = (
            legs_at(tracker.geom, c, seed=seed + k, extra=[[3.0, 2.0]])
            if len(c)
            else legs_at(tracker.geom, [[3.0, 2.0]], seed=seed + k)
        )
        out.append(tracker.update(r, t0 + k * dt))
    return out


def test_tracker_finds_standing_person_and_not_a_pole():
    tr = PersonTracker(HOKUYO)
    person = np.array([[0.7, 0.1], [0.7, -0.1]])
    est = run_static(tr, lambda k: person, 5)
    assert not est[0].found  # needs confirmation over scans
    assert est[-1].found and est[-1].status == "tracking"
    assert math.hypot(est[-1].x - 0.7 - 0.055, est[-1].y) < 0.05
    assert est[-1].cov.shape == (4, 4) and np.all(np.isfinite(est[-1].cov))
    assert est[-1].left_leg is not None and est[-1].right_leg is not None
    # A lone pole (one leg-sized circle) does not start a track.
    tr2 = PersonTracker(HOKUYO)
    est2 = run_static(tr2, lambda k: np.array([[0.8, 0.0]]), 10)
    assert not any(e.found for e in est2)


def test_occlusion_of_one_leg_keeps_the_track():
    tr = PersonTracker(HOKUYO)

    # Legs side by side, then one directly behind the other (occluded) for 0.5 s, then back.
    def centres(k):
        if 20 <= k < 38:
            return np.array([[0.7, 0.0], [0.9, 0.0]])
        return np.array([[0.8, 0.1], [0.8, -0.1]])

    est = run_static(tr, centres, 60)
    assert all(e.found for e in est[5:])
    assert all(math.hypot(e.x - 0.85, e.y) < 0.2 for e in est[5:])
    assert est[-1].left_leg.visible and est[-1].right_leg.visible


def test_lost_then_reacquired():
    cfg = TrackerConfig()
    tr = PersonTracker(HOKUYO, cfg)
    person = np.array([[0.8, 0.1], [0.8, -0.1]])
    n_gone = int(1.5 * cfg.lost_after_s / 0.028)
    est = run_static(
        tr, lambda k: person if (k < 20 or k >= 20 + n_gone) else np.zeros((0, 2)), 20 + n_gone + 10
    )
    assert est[19].found
    assert est[20 + n_gone - 1].status == "lost" and not est[20 + n_gone - 1].found
    assert est[20 + n_gone - 1].confidence == 0.0
    assert est[-1].found and est[-1].reacquisitions_count == 1


def test_bad_scans_are_dropped_and_counted_state_intact():
    now = [100.0]
    tr = PersonTracker(HOKUYO, clock=lambda: now[0])
    person = np.array([[0.8, 0.1], [0.8, -0.1]])
    est = run_static(tr, lambda k: person, 10, t0=99.0)
    good = est[-1]
    t_last = 99.0 + 9 * 0.028
    neg = legs_at(HOKUYO, person)
    neg[10] = -1.0
    bad = [
        (np.ones(HOKUYO.n_beams - 1), t_last + 0.03, "beam_count"),
        (np.full(HOKUYO.n_beams, np.nan), t_last + 0.03, "no_finite_beam"),
        (np.full(HOKUYO.n_beams, np.inf), t_last + 0.03, "no_finite_beam"),
        (neg, t_last + 0.03, "negative_range"),
        (legs_at(HOKUYO, person), t_last - 0.01, "stamp_backwards"),
        (legs_at(HOKUYO, person), t_last, "stamp_backwards"),
        (legs_at(HOKUYO, person), now[0] + 10.0, "stamp_future"),
        (np.ones((2, HOKUYO.n_beams)), t_last + 0.03, "beam_count"),
    ]
    for i, (r, t, why) in enumerate(bad):
        e = tr.update(r, t)
        assert not e.scan_ok and e.drop_reason == why
        assert e.dropped_count == i + 1
        assert (e.x, e.y, e.status) == (good.x, good.y, good.status)
    assert tr.validator.stats.by_reason["no_finite_beam"] == 2
    # The filter was not touched: the next good scan continues the track.
    e = tr.update(legs_at(HOKUYO, person), t_last + 0.028)
    assert e.scan_ok and e.found and math.hypot(e.x - good.x, e.y - good.y) < 0.03


def test_odometry_rotation_is_compensated():
    tr = PersonTracker(HOKUYO)
    world = np.array([[0.8, 0.1], [0.8, -0.1]])
    yaw = 0.0
    for k in range(40):
        dth = 0.02 if k else 0.0  # the rollator turns in place, 0.7 rad/s
        yaw += dth
        c = to_sensor(world, np.zeros(2), np.float64(yaw))
        e = tr.update(legs_at(HOKUYO, c, seed=k), k * 0.028, None if k == 0 else (0.0, 0.0, dth))
    truth = to_sensor(np.array([0.855, 0.0]), np.zeros(2), np.float64(yaw))
    assert e.found and math.hypot(e.x - truth[0], e.y - truth[1]) < 0.05
    assert math.hypot(e.vx, e.vy) < 0.2  # the person stands still in the world


def simulate_walk(p: WalkParams, geom, dt, t_end, mode):
    """mode 'rollator': laser 0.7 m ahead facing the user, moving with them, odometry given.
    mode 'follow': laser 1.7 m behind, facing the user's back, moving with them, no odometry."""
    t = np.arange(0.0, t_end, dt)
    a, b = walking_legs(p, t)
    v = p.stride_m * p.cadence_hz
    cfg = TrackerConfig()
    if mode == "rollator":
        sensor = np.stack([v * t + 0.7, np.zeros_like(t)], axis=1)
        yaw = np.full(t.size, math.pi)
        cfg.gait.heading_prior_rad = math.pi
    else:
        sensor = np.stack([v * t - 1.7, np.zeros_like(t)], axis=1)
        yaw = np.zeros(t.size)
    la, lb = to_sensor(a, sensor, yaw), to_sensor(b, sensor, yaw)
    tr = PersonTracker(geom, cfg)
    rng = np.random.default_rng(3)
    est = []
    for k in range(t.size):
        r = raycast_circles(geom, np.stack([la[k], lb[k]]), p.leg_radius_m, 0.01, rng)
        od = (-v * dt, 0.0, 0.0) if (mode == "rollator" and k) else None
        est.append(tr.update(r, t[k], od))
    return t, est, 0.5 * (la + lb)


@pytest.mark.parametrize(
    "mode,geom,dt,stride",
    [("rollator", HOKUYO, 0.028, 1.0), ("rollator", HOKUYO, 0.028, 0.6), ("follow", REAL, 0.1, 1.1)],
)
def test_gait_stride_length_and_events(mode, geom, dt, stride):
    p = WalkParams(stride_m=stride, cadence_hz=0.9)
    t, est, mid = simulate_walk(p, geom, dt, 10.0, mode)
    assert all(e.found for e in est[3:])
    pos_err = np.array([math.hypot(e.x - m[0], e.y - m[1]) for e, m in zip(est[20:], mid[20:], strict=True)])
    assert np.sqrt(np.mean(pos_err**2)) < 0.08
    strides = np.array([e.stride_length_m for e in est[int(3.0 / dt) :]])
    assert np.all(np.isfinite(strides))
    assert np.max(np.abs(strides - stride)) < 0.05, (strides.min(), strides.max())
    assert abs(est[-1].cadence_steps_per_s - 2 * p.cadence_hz) < 0.1
    events = [ev for e in est for ev in e.heel_strikes if ev.stamp_s > 1.0]
    legs = [ev.leg for ev in events]
    assert all(x != y for x, y in zip(legs, legs[1:], strict=False))  # left and right alternate
    ta, tb = strike_times(p, 10.0)
    for ev in events:
        ts = ta if ev.leg == "left" else tb
        # The separation peaks from the strike to the end of double support (0.1 of a stride here).
        assert np.min(np.abs(ts - ev.stamp_s)) < 0.1 / p.cadence_hz + dt
    heading = math.pi if mode == "rollator" else 0.0
    assert abs(math.remainder(est[-1].walking_orientation_rad - heading, 2 * math.pi)) < 0.15
    assert est[-1].gait_phase in ("left_swing", "right_swing", "double_support")
    assert 0.0 <= est[-1].gait_phase_rad < 2 * math.pi


def test_stride_estimate_holds_the_last_stride_and_starts_from_a_step():
    """The stride a consumer sees (HumanState.stride_length): twice the first step until a stride is
    complete, then the last complete stride, held through a strike whose stride fails its checks
    (here the first strike after a 1.5 s stop, too long for a step)."""
    from hilo.algorithms.legtracking.gait import GaitAnalyzer, GaitConfig

    p = WalkParams(stride_m=1.0, cadence_hz=0.9)
    dt = 0.028
    t = np.arange(0.0, 9.0, dt)
    walked = np.where(t < 4.0, t, np.where(t < 5.5, 4.0, t - 1.5))  # a stop from 4.0 to 5.5 s
    a, b = walking_legs(p, walked)
    mid = 0.5 * (a + b)
    vel = np.gradient(mid, dt, axis=0)
    gait = GaitAnalyzer(GaitConfig(heading_prior_rad=0.0))
    states = [
        gait.update(tk, a[k], b[k], vel[k], vel[k], vel[k], vel_is_world=True, com_pos=mid[k])
        for k, tk in enumerate(t)
    ]
    first_stride = next(k for k, g in enumerate(states) if math.isfinite(g.stride_length_m))
    first_step = next(k for k, g in enumerate(states) if math.isfinite(g.step_length_m))
    assert first_step < first_stride
    assert all(not math.isfinite(g.stride_estimate_m) for g in states[:first_step])
    for g in states[first_step:first_stride]:  # one step in: twice it
        assert g.stride_estimate_m == pytest.approx(2 * g.step_length_m)
        assert abs(g.stride_estimate_m - p.stride_m) < 0.1
    failed = [k for k in range(first_stride, len(t)) if not math.isfinite(states[k].stride_length_m)]
    assert failed, "the stop should fail a stride's checks"
    last = math.nan
    for g in states[first_stride:]:
        if math.isfinite(g.stride_length_m):
            last = g.stride_length_m
        assert g.stride_estimate_m == last  # held through the failed ones
    assert abs(states[-1].stride_estimate_m - p.stride_m) < 0.05
