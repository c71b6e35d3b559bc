"""`hilo hz`'s figures (RateMeter) on a controlled clock, and `hilo hz --json` as a process on loopback.
(`hilo echo` and `hilo list` as processes: test_bus.py.)"""

from __future__ import annotations

import json
import math
import threading
import time
import types

import pytest
from support import spawn, stop

from hilo.core import keys
from hilo.core import messages as m
from hilo.core.bus import Bus, RawSample
from hilo.tools import monitor

W0 = 1_700_000_000_000_000_000  # a wall-clock stamp (ns)


@pytest.fixture
def clock(monkeypatch):
    """The monitor's clocks, set by hand: [monotonic s, wall ns]."""
    now = [100.0, W0]
    monkeypatch.setattr(monitor, "time", types.SimpleNamespace(monotonic=lambda: now[0]))
    monkeypatch.setattr(m, "now_ns", lambda: now[1])
    return now


def _arrive(meter, clock, key, t, latency_ms=None, hop_ms=None, payload=None):
    """A sample arriving at monotonic t (wall: W0 + t - 100 s), stamped latency_ms / hop_ms before it."""
    clock[0] = t
    clock[1] = W0 + round((t - 100.0) * 1e9)
    msg = m.VelocityCommand(v=0.1)
    if latency_ms is not None:
        msg.header.source_stamp_ns = clock[1] - round(latency_ms * 1e6)
    if hop_ms is not None:
        msg.header.publish_stamp_ns = clock[1] - round(hop_ms * 1e6)
    body = msg.SerializeToString() if payload is None else payload
    meter.on_sample(RawSample(key, body, m.encoding_of(m.VelocityCommand)))


def test_rate_meter_rows(clock):
    """Rate = (n - 1) intervals over the span of the n arrivals in the window; jitter = the population
    sd of the intervals; latencies: nearest-rank percentiles of the samples in the window; count: all."""
    meter = monitor.RateMeter(window_s=5.0)
    for i in range(11):  # 10 Hz for 1 s; latencies 10..20 ms, 2 ms on the last hop
        _arrive(meter, clock, "hilo/a/cmd", 100.0 + 0.1 * i, latency_ms=10 + i, hop_ms=2)
    for t in (100.2, 100.3, 100.6):  # intervals 0.1 and 0.3 s
        _arrive(meter, clock, "hilo/b/cmd", t)
    _arrive(meter, clock, "hilo/c/cmd", 101.0, payload=b"\xff\xfe not protobuf")
    rows = {r["key"]: r for r in meter.rows()}
    assert list(rows) == ["hilo/a/cmd", "hilo/b/cmd", "hilo/c/cmd"]  # sorted by key
    a, b, c = rows["hilo/a/cmd"], rows["hilo/b/cmd"], rows["hilo/c/cmd"]
    assert a["type"] == "hilo.v1.VelocityCommand" and (a["count"], a["bad"]) == (11, 0)
    assert a["rate_hz"] == pytest.approx(10.0)  # 11 arrivals, 10 intervals of 0.1 s
    assert a["jitter_ms"] == pytest.approx(0.0, abs=1e-6)
    assert a["latency_p50_ms"] == pytest.approx(15.0) and a["latency_p99_ms"] == pytest.approx(20.0)
    assert a["hop_p50_ms"] == pytest.approx(2.0)
    assert b["rate_hz"] == pytest.approx(2 / 0.4)
    assert b["jitter_ms"] == pytest.approx(100.0)  # pstdev of (0.1, 0.3) s
    assert math.isnan(b["latency_p50_ms"]) and math.isnan(b["hop_p50_ms"])  # no stamps
    assert c["type"] == "?" and (c["count"], c["bad"]) == (1, 1)
    assert c["rate_hz"] == 0.0 and math.isnan(c["jitter_ms"])  # one arrival: no rate
    # 5 s after 100.55 only the last five of a's arrivals are in the window (the count keeps all).
    clock[0] = 105.55
    a = next(r for r in meter.rows() if r["key"] == "hilo/a/cmd")
    assert a["rate_hz"] == pytest.approx(10.0) and a["count"] == 11
    assert a["latency_p50_ms"] == pytest.approx(18.0)  # of 16..20 ms
    clock[0] = 200.0
    a = next(r for r in meter.rows() if r["key"] == "hilo/a/cmd")
    assert a["rate_hz"] == 0.0 and math.isnan(a["latency_p50_ms"]) and a["count"] == 11


def test_rate_meter_two_arrivals_at_one_instant_give_no_rate(clock):
    meter = monitor.RateMeter()
    _arrive(meter, clock, "hilo/a/cmd", 100.0)
    _arrive(meter, clock, "hilo/a/cmd", 100.0)
    (row,) = meter.rows()
    assert row["rate_hz"] == 0.0 and row["count"] == 2


def test_percentile_is_nearest_rank():
    assert math.isnan(monitor._percentile([], 50))
    assert monitor._percentile([5.0, 1.0, 3.0], 50) == 3.0
    xs = [float(i) for i in range(1, 101)]
    assert monitor._percentile(xs, 0) == 1.0 and monitor._percentile(xs, 100) == 100.0
    assert monitor._percentile(xs, 99) == 99.0


@pytest.mark.integration
def test_hz_json_across_processes(router):
    """`hilo hz KEYEXPR --json` in another process: a row per key of the expression (not another
    robot's), at the rate it was sent, with the undecodable samples counted."""
    k, other = keys.key("hz1", keys.CMD), keys.key("hz2", keys.CMD)
    done = threading.Event()
    with Bus(robot="hz1", service="test") as bus:
        pub, pub_other, raw = bus.publisher(k), bus.publisher(other), bus.raw_publisher(k)

        def publish() -> None:
            i = 0
            while not done.is_set():
                pub.put(m.VelocityCommand(v=0.1))
                pub_other.put(m.VelocityCommand(v=0.2))
                if i % 10 == 0:
                    raw.put(b"\xff\xfe garbage", m.encoding_of(m.VelocityCommand))
                i += 1
                time.sleep(0.05)

        t = threading.Thread(target=publish, daemon=True)
        t.start()
        proc = spawn(["hz", "hilo/hz1/**", "--duration", "1.5", "--window", "1", "--period", "0.5", "--json"])
        try:
            out, err = proc.communicate(timeout=20)
        finally:
            done.set()
            t.join(2)
            stop(proc)
    assert proc.returncode == 0, err
    assert "hilo/hz1/**:" in out  # the periodic table
    res = json.loads(out.strip().splitlines()[-1])
    assert set(res["metrics"]) == {k}, res["metrics"]
    row = res["metrics"][k]
    assert 12.0 < row["rate_hz_ratio"] < 30.0  # 20 Hz of good samples plus 2 Hz of garbage
    assert row["messages_count"] > row["bad_count"] >= 1
    assert 0.0 <= row["latency_p50_ms"] < 1000.0
    assert res["run"]["config"] == {"keyexpr": "hilo/hz1/**", "window_s": 1.0}


def test_echo_into_a_reader_that_goes_away_exits_quietly(router):
    """`hilo echo KEY | head -n 3`: once head exits, echo kept running with a BrokenPipeError traceback
    per sample. Now it stops, exit 0."""
    import select
    import subprocess

    k = keys.key("mon1", keys.ODOM)
    proc = spawn(["echo", k], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    done = threading.Event()
    try:
        with Bus(robot="mon1", service="pub") as bus:
            pub = bus.publisher(k)

            def publish():
                while not done.is_set():
                    pub.put(m.Odometry(x=1.0))
                    time.sleep(0.02)

            threading.Thread(target=publish, daemon=True).start()
            ready, _, _ = select.select([proc.stdout], [], [], 20)
            assert ready and proc.stdout.readline(), "echo printed nothing"
            proc.stdout.close()  # the reader goes away; samples keep coming
            rc = proc.wait(10)
            done.set()
        err = proc.stderr.read()
        assert rc == 0 and "Traceback" not in err and "BrokenPipeError" not in err, err
    finally:
        done.set()
        stop(proc)


@pytest.mark.parametrize("tool", ["echo", "hz", "list"])
@pytest.mark.parametrize("keyexpr", ["hilo/walker*", "hilo//x"])
def test_a_key_expression_zenoh_refuses_exits_2_with_the_reason(tool, keyexpr, capsys):
    """A typo in the key expression: exit 2 and Zenoh's reason in one line, before any bus is opened
    (it crashed with Zenoh's traceback from the subscribe)."""
    main = {"echo": monitor.main_echo, "hz": monitor.main_hz, "list": monitor.main_list}[tool]
    with pytest.raises(SystemExit) as e:
        main([keyexpr, "--connect", "tcp/127.0.0.1:9"])  # never reached: nothing listens there
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "invalid key expression" in err and "Traceback" not in err
