"""drive and the ODrive emulator in separate processes over the loopback inter-process CAN bus
(python-can-remote on 127.0.0.1, server started here on an ephemeral port), in real time."""

from __future__ import annotations

import logging
import subprocess
import sys
import time

import pytest

from hilo.canbus import cansimple as cs
from hilo.canbus.actuator import CanSimpleNetwork
from hilo.canbus.interfaces import child_env, spawn_remote_server
from hilo.drive.controller import DriveController

log = logging.getLogger(__name__)


def _tick_loop(ctl, t_end, period=0.01, command=None):
    out = []
    next_t = time.monotonic()
    while True:
        now = time.monotonic()
        if now >= t_end:
            return out
        if command is not None:
            command(now)
        out.append(ctl.tick(now))
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))


@pytest.mark.integration
@pytest.mark.slow
def test_drive_and_emulator_in_separate_processes():
    with spawn_remote_server(port=0, channel="t_remote") as srv:
        cfg = srv.client_config()
        assert cfg.host == "127.0.0.1" and srv.port > 0
        emu = subprocess.Popen(
            [sys.executable, "-m", "hilo.canbus.odrive_emulator", "--interface", "remote",
             "--port", str(srv.port), "--channel", "t_remote", "--nodes", "0,1", "--duration", "30"],
            stdout=subprocess.PIPE, text=True, env=child_env(),
        )  # fmt: skip
        net = None
        try:
            assert emu.stdout.readline().startswith("READY")
            net = CanSimpleNetwork.open(cfg)
            left, right = net.axis(0), net.axis(1, direction=-1)
            ctl = DriveController(left, right)
            net.start_reader()
            deadline = time.monotonic() + 5.0
            while (left.status() is None or right.status() is None) and time.monotonic() < deadline:
                time.sleep(0.01)
            assert left.status() is not None, "no heartbeat from the emulator process"
            ctl.start(time.monotonic())
            t0 = time.monotonic()
            last = {}

            def planner(now):
                ctl.command(0.5, 0.0, now)
                last["t"] = now

            st = _tick_loop(ctl, t0 + 1.5, command=planner)
            assert st[-1].armed == (True, True)
            assert st[-1].odometry is not None and st[-1].odometry.v_mps == pytest.approx(0.5, abs=0.03)
            # commands stop: ramp (0.5 m/s at 0.4 m/s^2 = 1.25 s) then hold
            st = _tick_loop(ctl, t0 + 4.0)
            first_stale = next(s.t for s in st if s.setpoint.stale)
            ramp_latency = first_stale - last["t"]
            # wheel deceleration from the encoder estimates, stamped on receipt, over >= 200 ms: a
            # sample received 20 ms late inflates a 50 ms difference by 1.7x (measured 0.78 on a loaded
            # machine) but a 200 ms one by 1.1x, and a step to standstill still reads 2.5 m/s^2
            est = sorted({(s.odometry.t, s.odometry.v_mps) for s in st if s.estimates_fresh})
            decel, j = 0.0, 0
            for ti, vi in est:
                while j < len(est) and est[j][0] - ti < 0.2:
                    j += 1
                if j < len(est):
                    decel = max(decel, (vi - est[j][1]) / (est[j][0] - ti))
            log.info("remote: ramp start %.1f ms after last command; max wheel decel from estimates %.3f m/s^2",
                     1e3 * ramp_latency, decel)  # fmt: skip
            assert ramp_latency <= 0.15
            assert st[-1].setpoint.holding and abs(st[-1].odometry.v_mps) < 0.01
            assert st[-1].armed == (True, True) and st[-1].errors == (0, 0)
            # ramp at 0.4 m/s^2 plus the wheel loop's overshoot stays under the 0.5 limit; 10 %
            # on top for receive-time jitter of the stamps on a shared machine (see above)
            assert decel <= 0.55
            # drive killed: no more ticks; the emulator's watchdog must disarm both axes
            t_kill = time.monotonic()
            disarmed_seen = None
            while time.monotonic() < t_kill + 2.0:
                sl, sr = left.status(), right.status()
                if not sl.armed and not sr.armed:
                    disarmed_seen = min(sl.stamp_s, sr.stamp_s) - t_kill
                    break
                time.sleep(0.005)
            assert disarmed_seen is not None, "watchdog did not disarm the axes"
            log.info("remote: disarm seen in heartbeats %.3f s after drive stopped", disarmed_seen)
            # 0.5 s watchdog + up to one 100 ms heartbeat period until drive hears of it
            assert disarmed_seen <= 0.5 + 0.1 + 0.05
            assert left.status().error & cs.AxisError.WATCHDOG_TIMER_EXPIRED
            assert right.status().error & cs.AxisError.WATCHDOG_TIMER_EXPIRED
        finally:
            if net is not None:
                net.close()
            emu.terminate()
            emu.wait(5)
