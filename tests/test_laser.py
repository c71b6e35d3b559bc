"""The rollator's laser driver: the SCIP 2.0 codec against the protocol's own examples, and `hilo laser`
as a real process on a sensor emulated on a pseudo-terminal (router fixture, loopback)."""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np
import pytest
from support import spawn, stop, wait_for

from hilo.algorithms.legtracking.scan import ScanGeometry
from hilo.core import keys
from hilo.core import messages as m
from hilo.core.bus import Bus
from hilo.laser import emulator, scip

ROBOT = "walker1"


# ---- the codec ----


def test_encoding_and_checksums_match_the_specification_examples():
    # SCIP 2.0's worked examples: 1234 in 2 characters is "CB", 5432 in 3 is "1Dh"; the status
    # lines "00" and "99" carry the checksums "P" and "b"
    assert scip.encode(1234, 2) == b"CB" and scip.decode(b"CB") == 1234
    assert scip.encode(5432, 3) == b"1Dh" and scip.decode(b"1Dh") == 5432
    assert chr(scip.checksum(b"00")) == "P" and chr(scip.checksum(b"99")) == "b"
    v = np.random.default_rng(0).integers(0, 1 << 18, 682)
    enc = scip.encode_array(v, 3)
    assert enc[:6] == scip.encode(int(v[0]), 3) + scip.encode(int(v[1]), 3)
    assert np.array_equal(scip.decode_array(enc, 3), v)
    with pytest.raises(ValueError):
        scip.encode(1 << 12, 2)


def test_measurement_parses_ranges_error_codes_and_rejects_a_bad_line():
    values = np.array([0, 19, 20, 1500, 5600, 5601, 262143] * 30)
    lines = scip.data_lines(scip.encode_array(values, 3))
    assert all(len(x) <= 65 for x in lines) and len(lines) == math.ceil(len(values) * 3 / 64)
    resp = [b"MD0044072501099", scip.with_checksum(b"99"), scip.with_checksum(scip.encode(123456, 4)), *lines]
    meas = scip.parse_measurement(resp)
    assert meas.timestamp_ms == 123456 and meas.scans_left == 99
    assert np.array_equal(meas.values_mm, values)
    r = scip.ranges_m(meas.values_mm, 20, 5600)
    assert np.isnan(r[:2]).all() and r[2] == pytest.approx(0.02) and r[4] == pytest.approx(5.6)
    assert np.isinf(r[5]) and np.isinf(r[6])
    bad = list(resp)
    bad[4] = bad[4][:-1] + bytes([bad[4][-1] ^ 1])
    with pytest.raises(scip.ScipError) as e:
        scip.parse_measurement(bad)
    assert e.value.kind == "checksum"
    refused = [b"MD0044072501000", scip.with_checksum(b"04")]
    with pytest.raises(scip.ScipError) as e:
        scip.parse_measurement(refused)
    assert e.value.kind == "status"


def test_response_reader_splits_responses_across_arbitrary_chunks():
    stream = b"PP\n00P\nDMIN:20;4\n\nQT\n00P\n\n"
    for cut in range(1, len(stream)):
        rd = scip.ResponseReader()
        got = rd.feed(stream[:cut]) + rd.feed(stream[cut:])
        assert got == [[b"PP", b"00P", b"DMIN:20;4"], [b"QT", b"00P"]]
    assert scip.parse_info([b"PP", b"00P", b"DMIN:20;4"]) == {"DMIN": "20"}
    with pytest.raises(scip.ScipError):
        scip.parse_info([b"PP", b"00P", b"DMIN:20;5"])


def test_timestamps_unwrap_and_keep_the_least_delayed_offset():
    tm = scip.TimestampMapper(window=50)
    base_ns = 10**18
    out = []
    for k in range(100):  # across the 24-bit wrap, each received 1-9 ms late
        dev_ms = (scip.TIMESTAMP_WRAP_MS - 1400 + 28 * k) % scip.TIMESTAMP_WRAP_MS
        true_ns = base_ns + 28_000_000 * k
        out.append(tm.stamp_ns(dev_ms, true_ns + (1 + (k * 7) % 9) * 1_000_000))
    d = np.diff(out)
    assert (d == 28_000_000).all()  # steady through the wrap
    # a stamp within the smallest delay seen (1 ms) of the true measurement time
    assert abs(out[-1] - (base_ns + 28_000_000 * 99)) <= 1_000_000


@pytest.mark.parametrize("late", [[40, 13, 0, 0, 0], [40, 0, 0, 0, 0]])
def test_timestamps_never_go_backwards_while_the_window_is_young(late):
    """The first scan read 40 ms late, the next 1 ms later (13 ms late) or on time: the window's minimum
    drops by more than a scan period, and the second stamp came out 1 ms after the first (the
    tracker's velocity jumps) or 12 ms before it (sensing drops such a scan)."""
    tm = scip.TimestampMapper(window=50)
    base_ns = 10**18
    received = [base_ns + 28_000_000 * k + d * 1_000_000 for k, d in enumerate(late)]
    out = [tm.stamp_ns(28 * k, r) for k, r in enumerate(received)]
    secs = [x * 1e-9 for x in out]  # as sensing reads them
    assert all(b - a >= 0.010 for a, b in zip(secs, secs[1:], strict=False)), np.diff(out)
    assert out[-1] == base_ns + 28_000_000 * 4  # on time again, at half-interval steps (54, 68, 84 ms)
    assert all(s - r <= 28_000_000 for s, r in zip(out, received, strict=True))  # not far in the future


def test_timestamps_of_a_burst_read_at_once_keep_their_steps_and_catch_up():
    """The driver starts with four scans waiting in the USB buffer and reads them in one go, then the
    scans come on time: every step at least half the device interval (a cap at the receipt gave
    0.1 ms steps), the lead over the receipt bounded and gone within a few scans."""
    tm = scip.TimestampMapper(window=50)
    base_ns = 10**18
    received = [base_ns + 100_000_000 + i * 100_000 for i in range(4)]  # measured 0, 28, 56, 84 ms
    received += [base_ns + 28_000_000 * k + 1_000_000 for k in range(4, 12)]  # then 1 ms late each
    out = [tm.stamp_ns(28 * k, r) for k, r in enumerate(received)]
    assert (np.diff(out) >= 14_000_000).all(), np.diff(out)
    lead_ms = [(s - r) / 1e6 for s, r in zip(out, received, strict=True)]
    assert max(lead_ms) <= 3 * 14 + 1, lead_ms
    assert lead_ms[-1] <= 0.0  # caught up: at the settled offset again
    assert out[-1] == base_ns + 28_000_000 * 11 + 1_000_000


class _NoBus:
    """What LaserService's constructor takes from a bus: no process, no Zenoh (only `_message` runs)."""

    class counters:  # noqa: N801 - a stand-in namespace
        @staticmethod
        def drop(*_a):
            return True

    def publisher(self, *_a, **_k):
        return None


def _service_at_ubg_params():
    from hilo.laser.service import LaserConfig, LaserService

    svc = LaserService(LaserConfig(), _NoBus())
    p = emulator.UBG_PARAMS
    svc.params, svc._first, svc._last = p, p.amin, p.amax
    step_ns = 1e9 * p.scan_time_s / p.ares
    svc._sweep_ns, svc._first_ns = int((p.amax + 1) * step_ns), int(p.amin * step_ns)
    return svc


def _meas(k: int) -> scip.Measurement:
    return scip.Measurement(timestamp_ms=28 * k, values_mm=np.full(682, 1500), scans_left=0)


def test_the_service_keeps_the_mappers_steps_for_scans_read_in_one_go():
    """At start the first scan is read 100 ms late (a busy core), the next three together just after
    the third is measured: while the window is young the mapper's floor puts their stamps ahead of that
    read, and capping each stamp at the read's time gave steps of 2.65, 0 and 0 ms (sensing dropped
    two scans as going backwards). The published stamps keep the mapper's half-scan floor."""
    svc = _service_at_ubg_params()
    on_time = [10**12 + svc._sweep_ns + 1_000_000 + 28_000_000 * k for k in range(10)]
    batches = [([0], on_time[0] + 100_000_000), ([1, 2, 3], on_time[3])] + [
        ([k], on_time[k]) for k in range(4, 10)
    ]
    stamps = [s for ks, read in batches for s in svc._stamps_of([_meas(k) for k in ks], read, 0)]
    assert (np.diff(stamps) >= 14_000_000).all(), np.diff(stamps) / 1e6


@pytest.mark.parametrize("stall_s", [0.15, 1.0, 3.0])
def test_scans_piled_up_by_a_stall_keep_their_spacing_and_do_not_lead_their_read(stall_s):
    """The driver stalls before its first read (a busy boot), then reads every scan waiting at once.
    Stamped one by one, they took the first one's offset (its whole wait) and the floor stacked the rest
    half a scan apart after it: after 1 s they led their read by 0.47 s, after 3 s by 1.5 s (the bus
    drops stamps 0.5 s ahead: 139 scans lost). Stamped as one batch, they keep the device's spacing."""
    svc = _service_at_ubg_params()
    n = int(stall_s / 0.028)
    on_time = [10**12 + svc._sweep_ns + 1_000_000 + 28_000_000 * k for k in range(n + 20)]
    batches = [(list(range(n)), on_time[n - 1])] + [([k], on_time[k]) for k in range(n, n + 20)]
    stamps, leads = [], []
    for ks, read in batches:
        for s in svc._stamps_of([_meas(k) for k in ks], read, 0):
            stamps.append(s)
            leads.append((s - read) / 1e6)
    assert (np.diff(stamps) >= 14_000_000).all(), np.diff(stamps) / 1e6
    assert max(leads) <= 0.0, max(leads)  # the first beam's stamp: before the read, by the sweep at least
    # and each scan stamped when it was measured, not when it was read: late by the 1 ms transfer of
    # the least delayed scan, which no receiver can see
    true_first_beam = [t - svc._sweep_ns - 1_000_000 + svc._first_ns for t in on_time]
    assert max(abs(s - t - 1_000_000) for s, t in zip(stamps, true_first_beam, strict=False)) < 1_000


def test_a_wall_clock_step_moves_the_laser_stamps_at_once():
    """The sensor's clock is mapped onto the monotonic clock: NTP stepping the wall clock 60 s forward
    at boot moves the stamps 60 s with it at the next scan. Mapped onto wall-clock receipts they stayed
    on the old clock for the mapper's 200-scan window (5.6 s), every forecast judged stale."""
    svc = _service_at_ubg_params()
    mono0, wall0 = 10**12, 1_700_000_000 * 10**9
    ages_s = []
    for k in range(400):
        read_mono = mono0 + svc._sweep_ns + 1_000_000 + 28_000_000 * k
        offset = wall0 - mono0 + (60 * 10**9 if k >= 300 else 0)
        (stamp,) = svc._stamps_of([_meas(k)], read_mono, offset)
        ages_s.append((read_mono + offset - stamp) / 1e9)  # the scan's age on the wall clock at its read
    assert max(ages_s) < 0.05, max(ages_s)  # the sweep (28 ms) less the steps before the first beam, + 1 ms


# ---- the driver as a process ----


@pytest.fixture
def device():
    dev, path = emulator.open_pty_device(corrupt_every=10)
    yield dev, path
    dev.close()


def test_laser_driver_publishes_the_sensor_scans_and_stops_it(router, device):
    dev, path = device
    with Bus(robot=ROBOT, service="test") as bus:
        scans, health = [], []
        bus.subscribe(keys.key(ROBOT, keys.SCAN), lambda msg, _k: scans.append((time.time_ns(), msg)))
        bus.subscribe(keys.health(ROBOT, "laser"), lambda msg, _k: health.append(msg))
        proc = spawn([sys.executable, "-m", "hilo.laser.service", "--config", "deploy/rollator/laser.toml",
                      "--set", f'port="{path}"', "--set", "health_period_s=0.2"])  # fmt: skip
        try:
            assert wait_for(lambda: len(scans) >= 60, 20), f"{len(scans)} scans"
            sent_before = dev.scans_sent
            assert wait_for(lambda: any(h.state == m.health_pb2.SERVICE_STATE_OK for h in health[-2:]), 5)
        finally:
            code = stop(proc)
        err = proc.stderr.read()
    assert code == 0, err[-2000:]
    # set-up as the driver documents it, and the laser switched off at the end
    assert dev.commands[:4] == [b"QT", b"SCIP2.0", b"PP", b"MD0044072501000"] and dev.commands[-1] == b"QT"
    geom = ScanGeometry.hokuyo_ubg04lx()
    msg = scans[-1][1]
    assert len(msg.ranges) == geom.n_beams
    assert msg.angle_min == pytest.approx(geom.angle_min) and msg.angle_increment == pytest.approx(
        geom.angle_increment
    )
    assert msg.scan_time == pytest.approx(0.028, abs=1e-4) and msg.header.frame_id == "laser"
    r = np.array(msg.ranges)
    assert np.isnan(r[np.abs(geom.angles) > math.radians(100.5)]).all()  # the emulator's no-echo beams
    ahead = r[np.abs(geom.angles) < math.radians(3)]  # the wall 3 m ahead, between the legs
    assert np.allclose(ahead, 3.0 / np.cos(geom.angles[np.abs(geom.angles) < math.radians(3)]), atol=0.002)
    # the nearer leg: its centre swings 0.5-0.7 m ahead, 0.1 m to the side, radius 0.06 m, so its
    # surface is hypot(0.5, 0.1) - 0.06 = 0.450 m away at the nearest (the scan may catch it there)
    # and hypot(0.6, 0.1) - 0.06 = 0.548 m where the legs cross
    assert 0.449 <= np.nanmin(r) <= 0.549
    # every 10th scan was corrupted on the wire: dropped and counted, none published half-read
    dropped = max(h.dropped.get("scip_checksum", 0) for h in health)
    assert dropped >= sent_before // 10 - 2
    assert len(scans) <= dev.scans_sent - dropped
    # stamps: strictly increasing, at the sensor's period, and at the first beam: the sensor stamps
    # step 0 and sends after the last step, so a scan arrives at least the sweep from the first beam
    # to the last (682 of 1024 steps of 28 ms: 18.6 ms) after its stamp, plus the transfer
    stamps = np.array([s.header.source_stamp_ns for _, s in scans])
    gaps = np.diff(stamps) / 1e6
    assert (gaps > 0).all() and np.median(gaps) == pytest.approx(28.0, abs=2.0)
    age_ms = np.array([t - s.header.source_stamp_ns for t, s in scans]) / 1e6
    sweep_ms = 28.0 * geom.n_beams / 1024
    assert age_ms.min() >= sweep_ms - 1.5 and np.median(age_ms) < sweep_ms + 8.0, (
        age_ms.min(),
        np.median(age_ms),
    )


def test_laser_driver_survives_a_silent_sensor_and_says_so(router):
    master, slave = os.openpty()  # a tty that never answers: a sensor that hangs, or the wrong device
    path = os.ttyname(slave)
    try:
        with Bus(robot=ROBOT, service="test") as bus:
            health = []
            bus.subscribe(keys.health(ROBOT, "laser"), lambda msg, _k: health.append(msg))
            proc = spawn([sys.executable, "-m", "hilo.laser.service", "--set", f'port="{path}"', "--set",
                          "health_period_s=0.2", "--set", "reply_timeout_s=0.3", "--set", "reopen_s=0.2"])  # fmt: skip
            try:
                assert wait_for(
                    lambda: any(h.state == m.health_pb2.SERVICE_STATE_DEGRADED and "no reply" in h.detail
                                for h in health), 10)  # fmt: skip
                assert proc.poll() is None
            finally:
                code = stop(proc)
    finally:
        os.close(master)
        os.close(slave)
    assert code == 0


def test_sensing_tracks_the_legs_in_the_driver_scans(router, device):
    """The robot's chain from the sensor on: `hilo laser` -> `hilo sensing` (deployed settings), unchanged."""
    dev, path = device
    with Bus(robot=ROBOT, service="test") as bus:
        humans = []
        bus.subscribe(keys.key(ROBOT, keys.HUMAN), lambda msg, _k: humans.append(msg))
        procs = [
            spawn([sys.executable, "-m", "hilo.laser.service", "--config", "deploy/rollator/laser.toml",
                   "--set", f'port="{path}"']),
            spawn([sys.executable, "-m", "hilo.sensing.service", "--config", "deploy/sim/sensing.toml"]),
        ]  # fmt: skip
        try:
            assert wait_for(lambda: sum(not h.lost for h in humans) >= 30, 30), f"{len(humans)} states"
        finally:
            codes = [stop(p) for p in reversed(procs)]
    assert codes == [0, 0], [p.stderr.read()[-1500:] for p in procs]
    # the emulated person: two legs 0.2 m apart, 0.6 m from the laser (which faces the user, behind
    # the robot), swinging +-0.1 m in antiphase: their centre stays put
    for h in [h for h in humans if not h.lost][-10:]:
        assert 0.5 < math.hypot(h.com.x, h.com.y) < 0.72 and abs(h.com.y) < 0.05
        assert 0.15 < abs(h.left_leg.y - h.right_leg.y) < 0.25
        assert math.hypot(h.com.vx, h.com.vy) < 0.15


def test_laser_driver_reopens_a_sensor_unplugged_and_plugged_back(router, tmp_path):
    """USB unplugged: the tty goes away (EIO). The driver reports it and reopens its port, here a
    link like a udev rule's, until the sensor is back, and then publishes its scans again."""
    link = tmp_path / "hokuyo"
    first, path1 = emulator.open_pty_device()
    os.symlink(path1, link)
    second = None
    with Bus(robot=ROBOT, service="test") as bus:
        scans, health = [], []
        bus.subscribe(keys.key(ROBOT, keys.SCAN), lambda msg, _k: scans.append(msg))
        bus.subscribe(keys.health(ROBOT, "laser"), lambda msg, _k: health.append(msg))
        proc = spawn([sys.executable, "-m", "hilo.laser.service", "--set", f'port="{link}"', "--set",
                      "health_period_s=0.2", "--set", "reopen_s=0.2", "--set", "reply_timeout_s=0.5"])  # fmt: skip
        try:
            assert wait_for(lambda: len(scans) >= 10, 20)
            first.close()  # unplugged: the tty goes away
            link.unlink()
            assert wait_for(
                lambda: any(h.state == m.health_pb2.SERVICE_STATE_DEGRADED for h in health[-3:]), 5
            )
            n_gone = len(scans)
            second, path2 = emulator.open_pty_device()  # plugged back (a new tty behind the link)
            os.symlink(path2, link)
            assert wait_for(lambda: len(scans) >= n_gone + 10, 10), "no scans after the sensor came back"
            assert proc.poll() is None
        finally:
            code = stop(proc)
            if second is not None:
                second.close()
    assert code == 0
    assert second.commands[:3] == [b"QT", b"SCIP2.0", b"PP"]


def _differences(a, b, prefix: str = "") -> list[str]:
    """`--set` items that turn dataclass instance a into b (leaves only)."""
    import dataclasses
    import json

    out = []
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(x):
            out += _differences(x, y, f"{prefix}{f.name}.")
        elif x != y and y is not None:  # TOML has no null: a None default cannot be --set
            out.append(f"{prefix}{f.name}={json.dumps(y)}")
    return out


@pytest.mark.slow
def test_the_real_laser_recording_through_the_driver_and_sensing_tracks_as_offline(router, shared_data):
    """The real outdoor recording (a URG-04LX: 1024 steps per turn, 245 of them recorded, 10 Hz)
    served by the emulator as that sensor, read by `hilo laser`, tracked by `hilo sensing`: the
    processes on the wire give the offline evaluation's figures on the same scans."""
    import dataclasses

    from hilo.algorithms.legtracking import TrackerConfig
    from hilo.data import legtracker as lt
    from hilo.sensing.eval_tracking import Trace, geometry_of, run_tracker, score

    rec = lt.load_scans(lt.default_paths()[0])
    ann = lt.load_annotations(
        lt.default_paths()[1], rec.bag_time_s, lt.followed_person_id(lt.default_paths()[1])
    )
    k0, n = 400, 150  # 15 s of walking, 150 annotated scans
    window = rec.ranges[k0 : k0 + n]
    urg = dataclasses.replace(emulator.UBG_PARAMS, model="URG-04LX (hilo emulator)", scan_rpm=600)
    first = urg.afrt + round(rec.angle_min / rec.angle_increment)
    last = first + rec.n_beams - 1
    scene = emulator.recorded_scene(window, first, urg)
    dev, path = emulator.open_pty_device(params=urg, scene=scene)
    # the tracker as the offline evaluation runs it on this recording: TrackerConfig()'s defaults (but
    # gait.laser_height_m, None there: it scales stride lengths only, and TOML cannot say None)
    tracker_sets = _differences(TrackerConfig.rollator(), TrackerConfig(), "tracker.")
    g = geometry_of(rec)
    sensing_sets = [f"laser.n_beams={g.n_beams}", f"laser.angle_min_rad={g.angle_min!r}",
                    f"laser.angle_increment_rad={g.angle_increment!r}", f"laser.range_max_m={g.range_max!r}",
                    "mount.yaw_rad=0.0", *tracker_sets]  # fmt: skip
    try:
        with Bus(robot=ROBOT, service="test") as bus:
            scans, humans = {}, {}
            bus.subscribe(
                keys.key(ROBOT, keys.SCAN), lambda s, _k: scans.__setitem__(s.header.source_stamp_ns, s)
            )
            bus.subscribe(
                keys.key(ROBOT, keys.HUMAN), lambda h, _k: humans.__setitem__(h.header.source_stamp_ns, h)
            )
            procs = [spawn([sys.executable, "-m", "hilo.sensing.service", "--config", "deploy/sim/sensing.toml",
                            *[a for x in sensing_sets for a in ("--set", x)]])]  # fmt: skip
            health = []
            bus.subscribe(keys.health(ROBOT, "sensing"), lambda h, _k: health.append(h))
            assert wait_for(lambda: len(health) >= 1, 20)  # sensing is up before the first scan goes out
            procs.append(spawn([sys.executable, "-m", "hilo.laser.service", "--set", f'port="{path}"',
                                "--set", f"first_step={first}", "--set", f"last_step={last}"]))  # fmt: skip
            try:
                assert wait_for(lambda: scene.served["n"] >= n + 5, 40), f"{scene.served['n']} scans served"
                time.sleep(0.5)
            finally:
                codes = [stop(p) for p in reversed(procs)]
    finally:
        dev.close()
    assert codes == [0, 0], [p.stderr.read()[-2000:] for p in procs]
    # which recorded scan each published one is: by content (the driver rounds to the millimetre)
    online = Trace(np.full((n, 2), np.nan), np.zeros(n, dtype=bool))
    finite = np.where(np.isfinite(window), window, -1.0)
    matched = 0
    for stamp, s in scans.items():
        r = np.asarray(s.ranges)
        k = int(np.argmin(np.abs(np.where(np.isfinite(r), r, -1.0) - finite).sum(1)))
        assert np.allclose(np.where(np.isfinite(r), r, -1.0), finite[k], atol=6e-4), (
            "a scan not of the recording"
        )
        h = humans.get(stamp)
        if h is not None and k < n:
            online.xy[k] = (h.com.x, h.com.y)
            online.found[k] = not h.lost
            matched += 1
    assert matched >= n - 3  # every scan the emulator served came through, tracked or not
    m = (ann.scan_index >= k0) & (ann.scan_index < k0 + n)
    a = lt.Annotations(ann.scan_index[m] - k0, ann.xy[m], ann.person_id[m], ann.bag_time_s[m], 0)
    sub = dataclasses.replace(
        rec, ranges=window, stamp_s=rec.stamp_s[k0 : k0 + n], bag_time_s=rec.bag_time_s[k0 : k0 + n]
    )
    offline = score(run_tracker(sub, TrackerConfig()), a)
    got = score(online, a)
    assert got["tracked_frac"] >= offline["tracked_frac"] - 0.03
    assert got["position_rmse_m"] == pytest.approx(offline["position_rmse_m"], abs=0.005)
    assert got["position_rmse_m"] <= 0.09  # the bar on this recording
