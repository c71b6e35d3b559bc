"""The offboard link on loopback: the robot's router with deploy/zenoh/robot-offboard.json5 (loopback
TCP for the robot's services, mutual TLS and access control for the offboard machine), certificates
from deploy/tls/make_certs.sh, and deploy/offboard.toml's learner connecting through it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time

import pytest
from support import HILO, REPO, free_port, listening, spawn, stop, wait_for

from hilo.core import keys
from hilo.core import messages as m
from hilo.core.bus import ENV_CONNECT, Bus, BusConfig

ZENOH = REPO / "deploy" / "zenoh"


def _weights(model: str = "assist_policy") -> m.ModelWeights:
    return m.ModelWeights(model=model, architecture="{}", version=7, sha256="0" * 64)


@pytest.fixture
def link(tmp_path, monkeypatch):
    """(robot tcp endpoint, the offboard session's config file, tmp_path) with the router running."""
    monkeypatch.delenv(ENV_CONNECT, raising=False)  # every session here names its own endpoints
    if shutil.which("openssl") is None:
        # as the shared_data fixture: skipped on a user's machine, a failure under CI, which has openssl
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("CI must have the openssl command (deploy/tls/make_certs.sh needs it)")
        pytest.skip("make_certs.sh needs the openssl command")
    tls = tmp_path / "tls"
    subprocess.run(["sh", str(REPO / "deploy/tls/make_certs.sh"), str(tls), "127.0.0.1"], check=True,
                   capture_output=True)  # fmt: skip
    tcp_port = free_port()
    tcp, tls_ep = f"tcp/127.0.0.1:{tcp_port}", f"tls/127.0.0.1:{free_port()}"
    robot_cfg = tmp_path / "robot.json5"
    robot_cfg.write_text((ZENOH / "robot-offboard.json5").read_text().replace("var/tls/", f"{tls}/"))
    offboard_cfg = tmp_path / "offboard.json5"
    offboard_cfg.write_text(
        (ZENOH / "offboard.json5")
        .read_text()
        .replace("var/tls/", f"{tls}/")
        .replace("tls/rollator.local:7448", tls_ep)
    )
    (tmp_path / "monitor.json5").write_text(  # a laptop watching, with its own certificate
        (ZENOH / "monitor.json5")
        .read_text()
        .replace("var/tls/", f"{tls}/")
        .replace("tls/rollator.local:7448", tls_ep)
    )
    router = spawn(["router", "--config", str(robot_cfg), "--listen", tcp, "--listen", tls_ep])
    try:
        assert wait_for(lambda: listening(tcp_port), 10), (
            router.stderr.read() if router.poll() is not None else ""
        )
        yield tcp, offboard_cfg, tmp_path
    finally:
        stop(router)


def test_offboard_publishes_its_policy_only_and_needs_its_certificate(link):
    tcp, offboard_cfg, tmp_path = link
    allowed = keys.weights("arm1", "assist_policy")  # the joint learner's output
    never = {  # a motor command, or a model that becomes one
        "cmd": (keys.key("walker1", keys.CMD), m.VelocityCommand(v=0.5, w=0.0)),
        "torque": (keys.key("arm1", keys.TORQUE), m.TorqueCommand(torque=1.0)),
        "walker_policy": (keys.weights("walker1", "policy"), _weights("policy")),
        "drive_health": (keys.health("arm1", "drive"), m.Health()),
    }
    with (
        Bus(BusConfig(connect=[tcp]), robot="arm1", service="robot") as robot,
        Bus(BusConfig(zenoh_config=str(offboard_cfg)), robot="arm1", service="offboard") as offboard,
    ):
        got = {name: [] for name in (*never, "weights", "transition")}
        robot.subscribe(allowed, lambda msg, _k: got["weights"].append(msg))
        for name, (key, _msg) in never.items():
            robot.subscribe(key, lambda msg, _k, name=name: got[name].append(msg))
        offboard.subscribe(keys.key("arm1", keys.TRANSITIONS), lambda msg, _k: got["transition"].append(msg))
        w_pub = offboard.publisher(allowed)
        pubs = {name: (offboard.publisher(key), msg) for name, (key, msg) in never.items()}
        tr_pub = robot.publisher(keys.key("arm1", keys.TRANSITIONS))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (got["weights"] and got["transition"]):
            w_pub.put(_weights())
            for pub, msg in pubs.values():
                pub.put(msg)
            tr_pub.put(m.Transition())
            time.sleep(0.1)
        for _ in range(5):  # more chances for the others to slip through
            for pub, msg in pubs.values():
                pub.put(msg)
            time.sleep(0.05)
        time.sleep(0.3)
    assert got["weights"] and got["weights"][0].version == 7  # what the offboard machine is for
    assert got["transition"]  # and what it learns from
    # the access control: it never drives the robot, replaces another model or speaks for a service
    assert {name: len(got[name]) for name in never} == dict.fromkeys(never, 0)
    # a client without a certificate is refused by the router (mutual TLS), even one that does not
    # offer mTLS itself
    no_cert = tmp_path / "no_cert.json5"
    drop = ("connect_private_key", "connect_certificate", "enable_mtls")
    no_cert.write_text(
        "\n".join(x for x in offboard_cfg.read_text().splitlines() if not any(d in x for d in drop))
    )
    with pytest.raises(Exception, match="(?i)connect"):
        Bus(BusConfig(zenoh_config=str(no_cert)), robot="arm1", service="intruder")


def test_offboard_manifest_runs_the_learner_against_the_robots_router(link):
    tcp, offboard_cfg, tmp_path = link
    cmd = ["learner", "--config", "deploy/joint/learner.toml", "--set", f"bus.zenoh_config={json.dumps(str(offboard_cfg))}",
           "--set", f"directory={json.dumps(str(tmp_path / 'learner'))}"]  # fmt: skip
    launcher = spawn(
        ["launch", "deploy/offboard.toml", "--set", f"service.learner.command={json.dumps(cmd)}"]
    )
    try:
        with Bus(BusConfig(connect=[tcp]), robot="arm1", service="robot") as robot:
            health = []
            robot.subscribe(keys.health("arm1", "learner"), lambda msg, _k: health.append(msg))
            assert wait_for(
                lambda: keys.alive("arm1", "learner") in robot.alive_now(keys.alive_all("arm1")), 30
            )
            assert wait_for(lambda: len(health) >= 1, 10)
            assert launcher.poll() is None
    finally:
        code = stop(launcher, timeout=10)
    assert code == 0, launcher.stderr.read()[-2000:]


def test_a_monitoring_laptop_sees_everything_and_can_put_nothing(link):
    """deploy/zenoh/monitor.json5 with the hilo-monitor certificate: its subscriptions get the robot's
    samples (and `hilo list` run with it sees the robot's services), but nothing it publishes, not even
    what the offboard learner may, and no liveliness token it declares reaches the robot."""
    tcp, _offboard_cfg, tmp_path = link
    monitor_cfg = tmp_path / "monitor.json5"
    tried = {
        "cmd": (keys.key("walker1", keys.CMD), m.VelocityCommand(v=0.5, w=0.0)),
        "assist_policy": (keys.weights("arm1", "assist_policy"), _weights()),
        "health": (keys.health("walker1", "planner"), m.Health()),
    }
    with (
        Bus(BusConfig(connect=[tcp]), robot="walker1", service="drive") as robot,
        Bus(BusConfig(zenoh_config=str(monitor_cfg)), robot="walker1", service="monitor") as laptop,
    ):
        robot.declare_alive()
        laptop.declare_alive()
        reached = {name: [] for name in tried}
        for name, (key, _msg) in tried.items():
            robot.subscribe(key, lambda msg, _k, name=name: reached[name].append(msg))
        seen = []
        laptop.subscribe("hilo/walker1/odom", lambda msg, _k: seen.append(msg))
        odom = robot.publisher(keys.key("walker1", keys.ODOM))
        pubs = [(laptop.publisher(key), msg) for key, msg in tried.values()]
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not seen:
            odom.put(m.Odometry())
            for pub, msg in pubs:
                pub.put(msg)
            time.sleep(0.1)
        for _ in range(5):
            for pub, msg in pubs:
                pub.put(msg)
            time.sleep(0.05)
        time.sleep(0.3)
        alive = robot.alive_now(keys.alive_all("walker1"))
        listed = subprocess.run(
            [*HILO, "list", "--zenoh-config", str(monitor_cfg), "--duration", "1.5", "--json"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert seen  # it watches
    assert {name: len(v) for name, v in reached.items()} == dict.fromkeys(tried, 0)  # and touches nothing
    assert alive == [keys.alive("walker1", "drive")]  # its own token never reached the robot
    assert listed.returncode == 0, listed.stderr[-2000:]
    listing = json.loads(listed.stdout.strip().splitlines()[-1])
    assert keys.alive("walker1", "drive") in listing["alive"]  # `hilo list` works through it
