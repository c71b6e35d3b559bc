"""hilo emg's serial loop in process, on a stand-in bus: a lost device is reopened."""

from __future__ import annotations

import os
import tty

import numpy as np
from support import StandInBus, wait_for

from hilo.core import keys
from hilo.emg.service import EmgService, EmgServiceConfig, SerialSourceConfig
from hilo.emg.sources import encode_frame


def _pty():
    """A pseudo-terminal in raw mode from the start (bytes written before the service opens it are not
    translated), as a USB serial device is."""
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


def _point(link, target: str) -> None:
    tmp = link.with_name(link.name + ".new")
    os.symlink(target, tmp)
    os.replace(tmp, link)  # atomic, as udev updates /dev/serial/by-id


def test_serial_loop_reopens_the_device_after_it_is_lost(tmp_path):
    """The device (a pty behind a stable symlink) goes away, the link dangles for a while, then a new
    device appears there: the loop counts the loss, retries every reopen_s, and reads the new one."""
    link = tmp_path / "ttyEMG"
    m1, s1, name1 = _pty()
    _point(link, name1)
    bus = StandInBus("emg")
    cfg = EmgServiceConfig(source="serial", serial=SerialSourceConfig(port=str(link), reopen_s=0.05))
    svc = EmgService(cfg, bus)
    svc.start()
    rng = np.random.default_rng(0)
    seq = 0

    def send(master: int) -> None:
        nonlocal seq
        os.write(master, encode_frame(seq, rng.normal(0, 100, (10, 2)).astype(np.int16), 1000))
        seq += 1

    def pump(master: int, cond, timeout: float = 3.0) -> bool:
        def step() -> bool:
            send(master)
            return cond()

        return wait_for(step, timeout, 0.01)

    m2 = s2 = None
    try:
        assert pump(m1, lambda: len(bus.sent(keys.EMG_RAW)) >= 3), "no blocks from the first device"
        # unplugged: the read fails (end of stream or EIO), the loop closes the device and retries a
        # link that points nowhere
        assert bus.counters.last_error == ""
        os.unlink(link)
        os.close(m1)
        os.close(s1)
        assert wait_for(lambda: bus.counters.last_error.startswith(str(link)), 2), "the loss went unseen"
        assert wait_for(lambda: "No such file" in bus.counters.last_error, 2), bus.counters.last_error
        n_before = len(bus.sent(keys.EMG_RAW))
        m2, s2, name2 = _pty()
        _point(link, name2)
        assert pump(m2, lambda: len(bus.sent(keys.EMG_RAW)) >= n_before + 3), "the new device was not read"
        assert svc._thread is not None and svc._thread.is_alive()
        last = bus.sent(keys.EMG_RAW)[-1]
        assert last.sample_rate_hz == 1000.0 and len(last.samples) == 20
    finally:
        svc.stop()
        for fd in (m2, s2):
            if fd is not None:
                os.close(fd)
    assert not svc._thread.is_alive()
