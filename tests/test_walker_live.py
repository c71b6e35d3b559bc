"""The walker's processes together on loopback: sim -> sensing over Zenoh; bus commands -> drive ->
CAN -> emulated ODrive wheel axes -> odometry, and what drive does when the commands stop."""

from __future__ import annotations

import json
import math
import signal
import time

import numpy as np
import pytest
from support import HILO, free_port, spawn, stop, wait_for

from hilo.core import keys
from hilo.core import messages as m
from hilo.core.bus import Bus

pytestmark = pytest.mark.integration


def test_sim_scans_are_tracked_by_sensing(router):
    sensing = spawn(["sensing", "--set", "robot=live1"])
    sim = spawn(["sim", "walker", "--set", "robot=live1", "--set", "start_delay_s=0.3"])
    humans: dict[int, m.HumanState] = {}
    truths: dict[int, m.SimTruth] = {}
    try:
        with Bus(robot="live1", service="probe") as bus:
            bus.subscribe(
                keys.key("live1", keys.HUMAN),
                lambda msg, k: humans.__setitem__(msg.header.source_stamp_ns, msg),
            )
            bus.subscribe(
                keys.truth("live1", "world"),
                lambda msg, k: truths.__setitem__(msg.header.source_stamp_ns, msg),
            )
            assert wait_for(lambda: len(humans) > 150, timeout=30), sim.stderr.read() if sim.poll() else ""
    finally:
        stop(sim)
        stop(sensing)
    pairs = [(h, truths[s]) for s, h in humans.items() if s in truths]
    assert len(pairs) > 100  # every estimate carries its scan's source stamp
    tracked = [(h, t) for h, t in pairs[20:] if not h.lost]  # after acquisition
    assert len(tracked) / len(pairs[20:]) > 0.95
    # No odometry here (base on the reference path): the odometry frame is the base frame.
    err = []
    for h, t in tracked:
        c, s = math.cos(t.robot.theta), math.sin(t.robot.theta)
        wx = t.robot.x + c * h.com.x - s * h.com.y
        wy = t.robot.y + s * h.com.x + c * h.com.y
        err.append(math.hypot(wx - t.user_com.x, wy - t.user_com.y))
    assert np.sqrt(np.mean(np.square(err))) < 0.10


def _odom_speed_trace(bus_robot: str, can_port: int, commands_for_s: float, v_cmd: float):
    """Drive the emulated base at v_cmd for a while, then stop sending; return the odometry trace and
    the monotonic time of the last command."""
    trace: list[tuple[float, float, bool]] = []
    with Bus(robot=bus_robot, service="probe") as bus:
        bus.subscribe(
            keys.key(bus_robot, keys.ODOM), lambda o, k: trace.append((time.monotonic(), o.v, o.armed))
        )
        assert wait_for(lambda: len(trace) > 5, timeout=20)
        pub = bus.publisher(keys.key(bus_robot, keys.CMD))
        t_end = time.monotonic() + commands_for_s
        while time.monotonic() < t_end:
            pub.put(m.VelocityCommand(v=v_cmd, w=0.0))
            time.sleep(0.028)
        t_last = time.monotonic()
        time.sleep(3.0)
    return trace, t_last


def test_drive_ramps_to_standstill_when_commands_stop(router):
    port = free_port()
    can = spawn(["can", "serve", "--port", str(port)])
    sim = spawn(["sim", "walker", "--set", "robot=live2", "--set", 'base="can"', "--set", f"can.port={port}"])
    drive = spawn(["drive", "--set", "robot=live2", "--set", f"can.port={port}"])
    try:
        trace, t_last = _odom_speed_trace("live2", port, commands_for_s=2.5, v_cmd=0.8)
    finally:
        for p in (drive, sim, can):
            stop(p)
    t = np.array([x[0] for x in trace])
    v = np.array([x[1] for x in trace])
    before = v[(t > t_last - 0.3) & (t < t_last)]
    assert before.mean() > 0.7, "the base did not reach the commanded speed"
    after = (t > t_last) & (t < t_last + 3.0)
    # The ramp starts within 150 ms of the last command: by then the speed has begun to fall.
    ramp_start = t[after][np.argmax(v[after] < before.mean() - 0.02)]
    assert ramp_start - t_last < 0.15 + 0.05  # + one odometry period and scheduling on a busy machine
    # ... and never decelerates faster than the limit (0.5 m/s^2), measured over 100 ms windows.
    tt, vv = t[after], v[after]
    for i in range(len(tt)):
        j = np.searchsorted(tt, tt[i] + 0.1)
        if j < len(tt):
            assert (vv[i] - vv[j]) / (tt[j] - tt[i]) < 0.5 * 1.15
    assert abs(v[-1]) < 0.02 and trace[-1][2], "standstill, and the axes stay armed"


def test_drive_sigterm_ramps_to_standstill_while_a_planner_still_commands(router):
    """SIGTERM to drive while commands keep coming (a planner still running): drive ignores them,
    ramps the wheels down within the deceleration limit, and exits 0 only once at standstill. The
    speed is the simulator's ground truth (drive's own odometry stops with it)."""
    port = free_port()
    can = spawn(["can", "serve", "--port", str(port)])
    sim = spawn(["sim", "walker", "--set", "robot=live3", "--set", 'base="can"', "--set", f"can.port={port}"])
    drive = spawn(["drive", "--set", "robot=live3", "--set", f"can.port={port}"])
    poses: list[tuple[float, float, float]] = []
    try:
        with Bus(robot="live3", service="probe") as bus:
            bus.subscribe(keys.truth("live3", "world"),
                          lambda t, k: poses.append((t.header.source_stamp_ns * 1e-9, t.robot.x, t.robot.y)))  # fmt: skip
            odom: list[float] = []
            bus.subscribe(keys.key("live3", keys.ODOM), lambda o, k: odom.append(o.v))
            assert wait_for(lambda: len(odom) > 5, timeout=20)
            pub = bus.publisher(keys.key("live3", keys.CMD))
            t_end = time.monotonic() + 6.0
            t_term = t_exit = None
            while time.monotonic() < t_end:  # commands go on after SIGTERM and after drive is gone
                pub.put(m.VelocityCommand(v=1.0, w=0.0))
                if t_term is None and time.monotonic() > t_end - 4.0:  # at speed: 1 m/s for ~1 s
                    drive.send_signal(signal.SIGTERM)
                    t_term = time.time()  # the truth's stamps are wall time
                if t_term is not None and t_exit is None and drive.poll() is not None:
                    t_exit = time.time()
                time.sleep(0.028)
            rc = drive.wait(5)
            t_exit = t_exit or time.time()
    finally:
        for p in (drive, sim, can):
            stop(p)
    assert rc == 0
    t = np.array([p[0] for p in poses])
    xy = np.array([p[1:] for p in poses])
    # speed over 200 ms windows of ground truth (stamped by the simulator), and its change over 200 ms
    i = np.searchsorted(t, t + 0.2)
    ok = i < len(t)
    tw = t[ok]
    v = np.hypot(*(xy[i[ok]] - xy[ok]).T) / (t[i[ok]] - tw)
    at_term = v[(tw > t_term - 0.5) & (tw < t_term - 0.2)]
    assert at_term.mean() > 0.9, "the base was not at speed when drive got SIGTERM"
    after = (tw > t_term) & (tw < t_exit)
    vv, ta = v[after], tw[after]
    j = np.searchsorted(ta, ta + 0.2)
    k = j < len(ta)
    decel = (vv[k] - vv[j[k]]) / (ta[j[k]] - ta[k])
    assert decel.max() < 0.5 * 1.15, "decelerated faster than the limit (0.5 m/s^2)"
    assert vv[-3:].max() < 0.05, "drive exited before standstill"
    assert 2.3 < t_exit - t_term < 3.4 + 0.5  # 1 m/s at the stale ramp's 0.4 m/s^2: 2.5 s


def test_sensing_geometry_comes_from_its_configuration(router):
    """A first scan with a wrong beam count does not become the norm: it is dropped, and so is one with
    other angles; the good scans around them are tracked (published)."""
    from hilo.core import config
    from hilo.sensing.service import Sensing, SensingConfig

    cfg = config.load(SensingConfig, None, ['robot="geo1"'])
    g = cfg.laser.geometry()
    with Bus(robot="geo1", service="sensing") as bus:
        svc = Sensing(cfg, bus)
        svc.start()
        sent = []
        svc.pub.put = lambda msg, source_stamp_ns=None: sent.append(source_stamp_ns)

        def scan(n=g.n_beams, angle_min=g.angle_min):
            s = m.LaserScan(
                angle_min=angle_min, angle_increment=g.angle_increment, range_min=0.02, range_max=4.0
            )
            s.ranges.extend([3.0] * n)
            s.header.source_stamp_ns = m.now_ns()
            return s

        assert svc.health_state() == (m.health_pb2.SERVICE_STATE_STARTING, "no scan yet")
        svc.on_scan(scan(n=100), "k")
        state, detail = svc.health_state()  # not "lost": nothing has been tracked at all
        assert state == m.health_pb2.SERVICE_STATE_DEGRADED and "every scan dropped" in detail
        svc.on_scan(scan(), "k")
        svc.on_scan(scan(angle_min=g.angle_min + 0.1), "k")
        svc.on_scan(scan(), "k")
        svc.stop()
    assert len(sent) == 2
    d = svc.counters.dropped
    assert d["bad_scan_beam_count"] == 1 and d["bad_scan_geometry"] == 1


def test_demo_stops_the_launch_in_order_once_the_walk_ends(tmp_path):
    """`hilo demo`'s ending: the simulator holds the user where a (2 s) walk ended, flags it in the
    truth, and the demo then stops the launch as Ctrl-C would, so that drive disarms the emulated
    axes while the simulator still runs them: no axis is lost on the way out, and all exit 0."""
    from hilo.tools import demo

    port, can_port = free_port(), free_port()
    walk = tmp_path / "walk.csv"
    t = np.arange(0.0, 2.0, 0.028)
    walk.write_text("".join(f"{x:.4f},{x:.4f},0.0,1.0,0.0\n" for x in t))
    sim = ["sim", "walker", "--set", f'trajectory="csv:{walk}"', "--set", 'at_end="hold"', "--set", 'base="can"',
           "--set", f"can.port={can_port}", "--set", 'wait_for=["drive"]', "--set", "start_delay_s=0.3"]  # fmt: skip
    manifest = tmp_path / "m.toml"
    manifest.write_text(
        "\n".join(
            [
                "[launch]",
                'robot = "walker1"',
                f'router = "tcp/127.0.0.1:{port}"',
                "grace_s = 5.0",
                "stop_timeout_s = 6.5",
                "status_log_period_s = 0.0",
                "[[service]]",
                'name = "can"',
                f'command = ["can", "serve", "--port", "{can_port}"]',
                "alive = false",
                "[[service]]",
                'name = "sim"',
                f"command = {json.dumps(sim)}",
                'after = ["can"]',
                'restart = "never"',
                "[[service]]",
                'name = "drive"',
                f'command = ["drive", "--set", "can.port={can_port}"]',
                'after = ["can", "sim"]',
            ]  # fmt: skip
        )
        + "\n"
    )
    log = tmp_path / "launch.log"
    command = [*HILO, "launch", str(manifest), "--exit-with", "sim", "--duration", "40"]
    t0 = time.monotonic()
    with log.open("w") as out:
        code = demo.run_until_walk_ends(command, f"tcp/127.0.0.1:{port}", "walker1", stdout=out, stderr=out)
    took = time.monotonic() - t0
    text = log.read_text()
    assert code == 0, text[-3000:]
    assert took < 30.0, (
        "the launch ran to --duration: the walk's end was not seen"
    )  # 2 s walk + start and stop
    assert "the walk has ended: the user stands there" in text
    assert "drive disarmed" in text
    assert "no heartbeat" not in text and "ERROR" not in text, text[-3000:]
