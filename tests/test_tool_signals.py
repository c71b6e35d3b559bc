"""The stand-alone device emulators stop on SIGTERM as on Ctrl-C (DESIGN.md: every hilo process stops
on SIGINT/SIGTERM): they caught Ctrl-C only, so SIGTERM (the launcher's, systemd's) killed them at
once, rc 143, with the CAN bus or the pseudo-terminal device left open."""

from __future__ import annotations

import signal

import pytest
from support import spawn


@pytest.mark.parametrize(
    "argv, ready",
    [(["sim", "odrive", "--interface", "virtual"], "READY"), (["sim", "laser-device"], "/dev/")],
)
def test_an_emulator_tool_exits_0_on_sigterm(argv, ready):
    proc = spawn(argv)
    try:
        assert proc.stdout.readline().startswith(ready)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
