"""The offboard link on loopback: the robot's router with deploy/zenoh/robot-offboard.json5 (loopback
TCP for the robot's services, mutual TLS and access control for the offboard machine), certificates
from deploy/tls/make_certs.sh, and deploy/offboard.toml's learner connecting through it."""

from __future__ import annotations

import json
import shutil
import subprocess
import time

import pytest
from support import REPO, free_port, spawn, stop, wait_for

from hilo.core import keys
from hilo.core import messages as m
from hilo.core.bus import ENV_CONNECT, Bus, BusConfig

ZENOH = REPO / "deploy" / "zenoh"


def _weights() -> m.ModelWeights:
    return m.ModelWeights(model="assist_policy", architecture="{}", version=7, sha256="0" * 64)


@pytest.fixture
def link(tmp_path, monkeypatch):
    """(robot tcp endpoint, the offboard session's config file, tmp_path) with the router running."""
    monkeypatch.delenv(ENV_CONNECT, raising=False)  # every session here names its own endpoints
    if shutil.which("openssl") is None:
        pytest.skip("make_certs.sh needs the openssl command")
    tls = tmp_path / "tls"
    subprocess.run(["sh", str(REPO / "deploy/tls/make_certs.sh"), str(tls), "127.0.0.1"], check=True,
                   capture_output=True)  # fmt: skip
    tcp, tls_ep = f"tcp/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    robot_cfg = tmp_path / "robot.json5"
    robot_cfg.write_text((ZENOH / "robot-offboard.json5").read_text().replace("var/tls/", f"{tls}/"))
    offboard_cfg = tmp_path / "offboard.json5"
    offboard_cfg.write_text(
        (ZENOH / "offboard.json5")
        .read_text()
        .replace("var/tls/", f"{tls}/")
        .replace("tls/rollator.local:7448", tls_ep)
    )
    router = spawn(["router", "--config", str(robot_cfg), "--listen", tcp, "--listen", tls_ep])
    try:
        assert wait_for(lambda: _connects(tcp), 10), router.stderr.read() if router.poll() is not None else ""
        yield tcp, offboard_cfg, tmp_path
    finally:
        stop(router)


def _connects(endpoint: str) -> bool:
    import socket

    host, port = endpoint.split("/")[1].rsplit(":", 1)
    with socket.socket() as s:
        return s.connect_ex((host, int(port))) == 0


def test_offboard_publishes_weights_but_never_commands_and_needs_its_certificate(link):
    tcp, offboard_cfg, tmp_path = link
    with (
        Bus(BusConfig(connect=[tcp]), robot="walker1", service="robot") as robot,
        Bus(BusConfig(zenoh_config=str(offboard_cfg)), robot="walker1", service="offboard") as offboard,
    ):
        got = {"weights": [], "cmd": [], "transition": []}
        robot.subscribe(keys.weights("walker1", "follow_policy"), lambda msg, _k: got["weights"].append(msg))
        robot.subscribe(keys.key("walker1", keys.CMD), lambda msg, _k: got["cmd"].append(msg))
        offboard.subscribe(
            keys.key("walker1", keys.TRANSITIONS), lambda msg, _k: got["transition"].append(msg)
        )
        w_pub = offboard.publisher(keys.weights("walker1", "follow_policy"))
        cmd_pub = offboard.publisher(keys.key("walker1", keys.CMD))
        tr_pub = robot.publisher(keys.key("walker1", keys.TRANSITIONS))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (got["weights"] and got["transition"]):
            w_pub.put(_weights())
            cmd_pub.put(m.VelocityCommand(v=0.5, w=0.0))
            tr_pub.put(m.Transition())
            time.sleep(0.1)
        for _ in range(5):  # more chances for a command to slip through
            cmd_pub.put(m.VelocityCommand(v=0.5, w=0.0))
            time.sleep(0.05)
        time.sleep(0.3)
    assert got["weights"] and got["weights"][0].version == 7  # what the offboard machine is for
    assert got["transition"]  # and what it learns from
    assert got["cmd"] == []  # the access control: an offboard machine never drives the robot
    # without the client certificate the TLS link is refused (mutual TLS)
    no_cert = tmp_path / "no_cert.json5"
    text = offboard_cfg.read_text()
    no_cert.write_text(
        "\n".join(
            x for x in text.splitlines() if "connect_private_key" not in x and "connect_certificate" not in x
        )
    )
    with pytest.raises(Exception, match="(?i)connect"):
        Bus(BusConfig(zenoh_config=str(no_cert)), robot="walker1", service="intruder")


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
