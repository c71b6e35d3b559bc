"""Helpers for tests that start real processes (loopback only, ephemeral ports, bounded waits), and a
stand-in bus for tests of a service object without Zenoh."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HILO = [sys.executable, "-m", "hilo.cli"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    """Whether something accepts TCP connections on 127.0.0.1:port (a router that has started)."""
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def wait_for(cond: Callable[[], bool], timeout: float = 5.0, period: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(period)
    return cond()


def spawn(args: list[str], env: dict[str, str] | None = None, **kw) -> subprocess.Popen:
    """Start `hilo ARGS...` (or a full argv when args[0] is an executable path) in its own process group."""
    argv = args if args and (args[0] == sys.executable or os.path.isabs(args[0])) else HILO + args
    full_env = dict(os.environ)
    full_env.update(env or {})
    full_env.setdefault("PYTHONUNBUFFERED", "1")
    return subprocess.Popen(
        argv,
        env=full_env,
        cwd=REPO,
        stdout=kw.pop("stdout", subprocess.PIPE),
        stderr=kw.pop("stderr", subprocess.PIPE),
        text=kw.pop("text", True),
        start_new_session=True,
        **kw,
    )


def stop(proc: subprocess.Popen, timeout: float = 5.0) -> int:
    """SIGTERM, then SIGKILL after timeout; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout)
    return proc.returncode


class StandInPublisher:
    def __init__(self, key: str):
        self.key = key
        self.sent: list = []

    def put(self, msg, source_stamp_ns: int | None = None) -> None:
        if source_stamp_ns is not None:  # as Publisher.put: the receiver sees the stamp in the header
            msg.header.source_stamp_ns = source_stamp_ns
        self.sent.append(msg)


class StandInBus:
    """What a service object takes from a Bus, without Zenoh: real counters, publishers that keep what
    they are given (one per key), and the callbacks it subscribes (the test calls them)."""

    def __init__(self, service: str = ""):
        from hilo.core.health import Counters

        self.counters = Counters(service)
        self.pubs: dict[str, StandInPublisher] = {}
        self.subs: dict[str, Callable] = {}

    def publisher(self, key: str, msg_type=None, **_kw) -> StandInPublisher:
        return self.pubs.setdefault(key, StandInPublisher(key))

    def subscribe(self, key: str, callback: Callable, msg_type=None, **_kw) -> None:
        self.subs[key] = callback

    def sent(self, topic: str) -> list:
        """What went out on the key of `topic` (hilo/<robot>/<topic>), in order; [] before any."""
        for key, pub in self.pubs.items():
            if key.endswith("/" + topic):
                return list(pub.sent)
        return []
