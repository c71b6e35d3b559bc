"""The service lifecycle in a real process: config printed, liveliness, health, clean SIGTERM."""

from __future__ import annotations

import sys
import time

import pytest
from support import spawn, stop, wait_for

from hilo.core import keys
from hilo.core import messages as m
from hilo.core.bus import Bus

# A minimal real service: it counts human states and republishes their x as a command.
SERVICE = """
import sys
from hilo.core import keys, messages as m
from hilo.core.service import Service, run

class Relay(Service):
    name = "relay"
    def start(self):
        self.pub = self.bus.publisher(self.key(keys.CMD))
        self.bus.subscribe(self.key(keys.HUMAN), self.on_human)
    def on_human(self, msg, key):
        self.pub.put(m.VelocityCommand(v=msg.com.x), source_stamp_ns=msg.header.source_stamp_ns)

sys.exit(run(Relay, sys.argv[1:]))
"""


def test_service_lifecycle(router):
    proc = spawn([sys.executable, "-c", SERVICE, "--set", "robot=s1", "--set", "health_period_s=0.2"])
    health: list[m.Health] = []
    cmds: list[m.VelocityCommand] = []
    with Bus(robot="s1", service="test") as bus:
        bus.subscribe(keys.health("s1", "relay"), lambda msg, k: health.append(msg))
        bus.subscribe(keys.key("s1", keys.CMD), lambda msg, k: cmds.append(msg))
        assert wait_for(lambda: bus.alive_now(keys.alive_all("s1")) == ["hilo/s1/alive/relay"], timeout=10)
        pub = bus.publisher(keys.key("s1", keys.HUMAN))
        raw = bus.raw_publisher(keys.key("s1", keys.HUMAN))
        src = m.now_ns()
        for i in range(5):
            raw.put(b"garbage", m.encoding_of(m.HumanState))
            h = m.HumanState()
            h.com.x = 0.1 * i
            pub.put(h, source_stamp_ns=src + i)
            time.sleep(0.02)
        assert wait_for(lambda: len(cmds) >= 5, timeout=5)
        assert cmds[0].header.source_stamp_ns == src  # the source stamp travels downstream unchanged
        assert wait_for(lambda: any(h.dropped.get("undecodable", 0) >= 5 for h in health), timeout=5)
        assert proc.poll() is None, "bad input must not crash the service"
        last = health[-1]
        assert last.service == "relay" and last.pid == proc.pid
        t0 = time.monotonic()
        assert stop(proc) == 0
        assert time.monotonic() - t0 < 3
    err = proc.stderr.read()
    assert '"robot": "s1"' in err  # configuration printed at start
    assert "stopped" in err


def test_bad_configuration_is_refused_clearly(router):
    proc = spawn([sys.executable, "-c", SERVICE, "--set", "no_such_key=1"])
    proc.wait(10)
    assert proc.returncode != 0
    assert "unknown key" in proc.stderr.read()


def test_service_flags_are_set_overrides():
    """`hilo sim walker --base can --trajectory ...` (the issue's flags) set the same values as --set,
    which, given too, wins."""
    from hilo.core.service import load_service_config
    from hilo.sim.walker import SimWalker

    c = load_service_config(SimWalker, ["--base", "can", "--trajectory", "walking:vicon_zerowire"])
    assert (c.base, c.trajectory) == ("can", "walking:vicon_zerowire")
    assert load_service_config(SimWalker, ["--base", "can", "--set", 'base="reference"']).base == "reference"
    assert load_service_config(SimWalker, []).base == "reference"


@pytest.mark.parametrize(
    "setting", ["health_period_s=0", "health_period_s=nan", "health_period_s=-1", "log_level='DEBG'"]
)
def test_a_health_period_or_log_level_no_service_can_run_with_exits_2(setting):
    """health_period_s 0 sent 48,000 health messages in 2 s, nan spun a core and sent none; a typo'd
    log level was ignored silently."""
    from hilo.core.service import BadConfiguration, load_service_config
    from hilo.sim.walker import SimWalker

    with pytest.raises(BadConfiguration) as e:
        load_service_config(SimWalker, ["--set", setting])
    assert e.value.code == 2 and setting.split("=")[0] in str(e.value)


@pytest.mark.parametrize("robot", ['"a/b"', '""', '"r*"'])
def test_a_robot_id_no_key_can_hold_exits_2_before_the_bus_opens(robot, monkeypatch):
    """The id was checked when the first key was built, after the bus had opened: a ValueError's
    traceback and exit 1, which `hilo launch` restarts (a configuration error exits 2)."""
    from hilo.core import service
    from hilo.sim.walker import SimWalker

    monkeypatch.setattr(service, "Bus", lambda *a, **k: pytest.fail("the bus opened"))
    with pytest.raises(service.BadConfiguration) as e:
        service.run(SimWalker, ["--set", f"robot={robot}"])
    assert e.value.code == 2 and "robot id" in str(e.value)


def test_a_failing_handler_logs_its_traceback_once(router, caplog):
    """A handler that always raises: counted every time, its traceback logged once (it was logged for
    every sample: 28 in 3 s at 10 Hz)."""
    import logging

    from support import wait_for

    from hilo.core import keys
    from hilo.core import messages as m
    from hilo.core.bus import Bus

    k = keys.key("svc1", keys.ODOM)
    with Bus(robot="svc1", service="a") as a, Bus(robot="svc1", service="b") as b:

        def boom(msg, key):
            raise RuntimeError("boom")

        b.subscribe(k, boom)
        pub = a.publisher(k)
        with caplog.at_level(logging.ERROR, logger="hilo.core.bus"):
            assert wait_for(lambda: (pub.put(m.Odometry()), b.counters.dropped["handler_error"] >= 5)[1], 10)
        tracebacks = [r for r in caplog.records if r.exc_info and "handler for" in r.getMessage()]
        assert len(tracebacks) == 1
