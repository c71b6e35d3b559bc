"""The service lifecycle in a real process: config printed, liveliness, health, clean SIGTERM."""

from __future__ import annotations

import sys
import time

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
