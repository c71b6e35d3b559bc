"""Shared fixtures. Tests that need ../shared/data take `shared_data`: it skips with the reason on a
user's machine without the data, and fails under CI (CI=true), where the data is always present."""

from __future__ import annotations

import gc
import json
import os

import pytest

from hilo.data.paths import DataNotFound, data_root, missing_sets


@pytest.fixture(scope="session")
def shared_data():
    try:
        root = data_root()
        if missing := missing_sets(root):  # HILO_DATA at a folder without the data: not the data
            raise DataNotFound(f"{root} lacks the shared data's {', '.join(missing)}")
        return root
    except DataNotFound as e:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI must have the shared data: {e}")
        pytest.skip(str(e))


@pytest.fixture
def json_line(capsys):
    """Reads what a command printed since the last read and returns its final line as JSON: the
    {metrics, run} document that `--json` ends with (DESIGN.md, "Command-line conventions")."""

    def read() -> dict:
        return json.loads(capsys.readouterr().out.strip().splitlines()[-1])

    return read


@pytest.fixture
def router(monkeypatch):
    """A `hilo router` on an ephemeral loopback port; HILO_ZENOH_CONNECT points this process and its
    children at it. Yields the endpoint."""
    from support import free_port, listening, spawn, stop, wait_for

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = spawn(["router", "--listen", endpoint])
    if not wait_for(lambda: listening(port), timeout=10):
        stop(proc)
        pytest.fail("hilo router did not start: " + (proc.stderr.read() if proc.stderr else ""))
    monkeypatch.setenv("HILO_ZENOH_CONNECT", endpoint)
    # The test's own collections leave out what was alive before it: a full run leaves this process's
    # heap large, and one collection of it took 0.97 s on 2 loaded cores, a stall of everything this
    # process does on the bus in real time (publishing commands every scan, say). Objects freed by
    # reference counting still go; only cycles among the frozen wait for the next test's collections.
    gc.freeze()
    try:
        yield endpoint
    finally:
        gc.unfreeze()
        stop(proc)
