"""The sensor's side of SCIP 2.0 on a pseudo-terminal: a stand-in for the rollator's Hokuyo
UBG-04LX-F01 with which `hilo laser` is tested, and tried without the sensor (`hilo sim laser-device`
prints the tty to point `hilo laser` at).

It answers SCIP2.0, VV, PP, II, BM, QT, RS, GD and MD (continuous 3-character ranges at the scan
period, its own millisecond clock stamping each scan). The ranges come from `scene(t_s)` (mm per
step of the sensor's AMIN..AMAX), by default a room with a person's two legs in front of the sensor,
or from a recording played scan by scan (`recorded_scene`).
Its PP values are the UBG-04LX-F01's as `hilo.algorithms.legtracking.scan` defines them; a real
sensor's come from its own PP reply, which the driver reads."""

from __future__ import annotations

import argparse
import logging
import math
import os
import select
import threading
import time
from collections.abc import Callable

import numpy as np

from hilo.algorithms.legtracking.scan import UBG04LX_RANGE_M, UBG04LX_SLIT_DIVISION, UBG04LX_STEPS
from hilo.laser import scip

log = logging.getLogger(__name__)

UBG_PARAMS = scip.SensorParams(
    model="UBG-04LX-F01 (hilo emulator)",
    dmin_mm=int(UBG04LX_RANGE_M[0] * 1000),
    dmax_mm=5600,  # the family reports up to 5.6 m (guaranteed 4 m)
    ares=UBG04LX_SLIT_DIVISION,
    amin=UBG04LX_STEPS[0],
    amax=UBG04LX_STEPS[2],
    afrt=UBG04LX_STEPS[1],
    scan_rpm=round(60 / 0.028),  # 28 ms per scan
)


def legs_scene(params: scip.SensorParams = UBG_PARAMS, distance_m: float = 0.6, sway_m: float = 0.1):
    """A wall 3 m ahead (no echo beyond 100 deg to either side: error code 0) and two legs of 6 cm
    radius 0.2 m apart at `distance_m`, swinging +-`sway_m` along the view at 1 Hz in antiphase."""
    ang = params.angle_of(np.arange(params.amin, params.amax + 1))
    with np.errstate(divide="ignore"):
        wall = np.minimum(np.where(np.abs(np.cos(ang)) > 1e-3, 3.0 / np.abs(np.cos(ang)), np.inf), 5.0)

    def scene(t_s: float) -> np.ndarray:
        r = wall
        for side, phase in ((0.1, 0.0), (-0.1, math.pi)):
            cx = distance_m + sway_m * math.sin(2 * math.pi * t_s + phase)
            # ray-circle intersection: |p - c| = rad along the unit ray (cos a, sin a)
            b = cx * np.cos(ang) + side * np.sin(ang)
            disc = b * b - (cx * cx + side * side - 0.06**2)
            hit = (disc >= 0) & (b > 0)
            r = np.where(hit, np.minimum(r, b - np.sqrt(np.maximum(disc, 0))), r)
        mm = np.round(r * 1000).astype(np.int64)
        mm[np.abs(ang) > math.radians(100)] = 0  # no echo
        return mm

    return scene


def recorded_scene(ranges_m: np.ndarray, first_step: int, params: scip.SensorParams):
    """Recorded scans (scans x beams, metres, NaN/inf where no return) served in order, one per MD
    scan and then the last one held, on steps first_step.. of a sensor with `params`: the steps the
    recording lacks and its beams without a return go out as error code 0 (no echo)."""
    n_steps = params.amax - params.amin + 1
    lo = first_step - params.amin
    if lo < 0 or lo + ranges_m.shape[1] > n_steps:
        raise ValueError(
            f"{ranges_m.shape[1]} beams from step {first_step} do not fit {params.amin}..{params.amax}"
        )
    with np.errstate(invalid="ignore"):
        mm = np.where(np.isfinite(ranges_m), np.round(ranges_m * 1000), 0).astype(np.int64)
    served = {"n": 0}

    def scene(_t_s: float) -> np.ndarray:
        out = np.zeros(n_steps, dtype=np.int64)
        out[lo : lo + mm.shape[1]] = mm[min(served["n"], len(mm) - 1)]
        served["n"] += 1
        return out

    scene.served = served
    return scene


class ScipDevice:
    """Serves SCIP 2.0 on `fd` (a pty master) from a thread. `corrupt_every`: every n-th MD scan goes
    out with one data line's checksum wrong (as line noise would), for tests of the driver."""

    def __init__(self, fd: int, params: scip.SensorParams = UBG_PARAMS,
                 scene: Callable[[float], np.ndarray] | None = None, corrupt_every: int = 0):  # fmt: skip
        self.fd = fd
        self.params = params
        self.scene = scene or legs_scene(params)
        self.corrupt_every = corrupt_every
        self.commands: list[bytes] = []  # every command received, for tests
        self.held_fds: list[int] = []  # closed with the device (open_pty_device's slave side)
        self.scans_sent = 0
        self._t0 = time.monotonic()
        self._laser_on = False
        self._md: tuple[int, int, int] | None = None  # (first, last, scans left or 0 = endless)
        self._md_echo = b""
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="scip-device", daemon=True)

    def start(self) -> ScipDevice:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def close(self) -> None:
        """Stop, and close the pty (to a driver: the sensor unplugged)."""
        self.stop()
        for fd in (self.fd, *self.held_fds):
            os.close(fd)
        self.held_fds = []

    # -- the device ------------------------------------------------------------------------------
    def clock_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) % scip.TIMESTAMP_WRAP_MS

    def _write(self, data: bytes) -> None:
        with self._lock:
            view = memoryview(data)
            while view:
                try:
                    n = os.write(self.fd, view)
                except BlockingIOError:
                    select.select([], [self.fd], [], 0.1)
                    continue
                except OSError:  # the other side went away
                    return
                view = view[n:]

    def _reply(self, echo: bytes, status: bytes, lines: list[bytes] = ()) -> None:
        self._write(b"".join(x + scip.LF for x in [echo, scip.with_checksum(status), *lines]) + scip.LF)

    def _scan_lines(self, first: int, last: int, corrupt: bool = False) -> list[bytes]:
        values = self.scene(time.monotonic() - self._t0)
        sel = values[first - self.params.amin : last - self.params.amin + 1]
        lines = scip.data_lines(scip.encode_array(np.clip(sel, 0, (1 << 18) - 1), 3))
        if corrupt:
            bad = lines[len(lines) // 2]
            lines[len(lines) // 2] = bad[:-1] + bytes([0x30 + ((bad[-1] - 0x30 + 1) & 0x3F)])
        # stamped at step 0 of the scan, sent once its last step is measured (SCIP 2.0, "Time Stamp")
        sweep_ms = round(1000 * self.params.scan_time_s * (last + 1) / self.params.ares)
        stamp = (self.clock_ms() - sweep_ms) % scip.TIMESTAMP_WRAP_MS
        return [scip.with_checksum(scip.encode(stamp, 4)), *lines]

    def _info(self, name: str) -> list[bytes]:
        p = self.params
        items = {
            "VV": [("VEND", "Hokuyo Automatic Co., Ltd. (emulated)"), ("PROD", p.model), ("FIRM", "hilo"),
                   ("PROT", "SCIP 2.0"), ("SERI", "H0000000")],
            "PP": [("MODL", p.model), ("DMIN", p.dmin_mm), ("DMAX", p.dmax_mm), ("ARES", p.ares),
                   ("AMIN", p.amin), ("AMAX", p.amax), ("AFRT", p.afrt), ("SCAN", p.scan_rpm)],
            "II": [("MODL", p.model), ("LASR", "ON" if self._laser_on else "OFF"), ("SCSP", p.scan_rpm),
                   ("MESM", "Measuring" if self._md else "Idle"), ("SBPS", "USB only"), ("TIME", self.clock_ms())],
        }[name]  # fmt: skip
        lines = []
        for k, v in items:
            body = f"{k}:{v}".encode()
            lines.append(body + b";" + bytes([scip.checksum(body)]))  # the checksum covers LABEL:value
        return lines

    def _handle(self, line: bytes) -> None:
        self.commands.append(line)
        name = line[:2]
        if line == b"SCIP2.0":
            self._reply(line, b"0E")  # already in SCIP 2.0, as a SCIP 2.0 sensor answers
        elif name in (b"VV", b"PP", b"II"):
            self._reply(line, scip.STATUS_OK, self._info(name.decode()))
        elif name == b"BM":
            self._laser_on = True
            self._reply(line, scip.STATUS_OK)
        elif name in (b"QT", b"RS"):
            self._laser_on, self._md = False, None
            self._reply(line, scip.STATUS_OK)
        elif name in (b"GD", b"MD"):
            try:
                first, last = int(line[2:6]), int(line[6:10])
                scans = int(line[13:15]) if name == b"MD" else 0
            except ValueError:
                self._reply(line, b"0C")  # parameter error
                return
            if not (self.params.amin <= first <= last <= self.params.amax):
                self._reply(line, b"04")  # start or end step out of range
            elif name == b"GD":
                if self._laser_on:
                    self._reply(line, scip.STATUS_OK, self._scan_lines(first, last))
                else:
                    self._reply(line, b"02")  # laser off
            else:
                self._laser_on = True  # MD lights the laser itself
                self._md, self._md_echo = (first, last, scans), line
                self._reply(line, scip.STATUS_OK)
        else:
            self._reply(line, b"0E")  # unknown command

    def _send_md_scan(self) -> None:
        first, last, left = self._md
        self.scans_sent += 1
        corrupt = bool(self.corrupt_every) and self.scans_sent % self.corrupt_every == 0
        if left:
            left -= 1
        echo = self._md_echo[:13] + f"{left:02d}".encode() + self._md_echo[15:]
        self._reply(echo, scip.STATUS_SCAN, self._scan_lines(first, last, corrupt))
        if self._md[2] and left == 0:
            self._md = None
        elif self._md is not None:
            self._md = (first, last, left)

    def _run(self) -> None:
        buf = b""
        period = self.params.scan_time_s
        next_scan = time.monotonic() + period
        while not self._stop.is_set():
            timeout = max(0.0, next_scan - time.monotonic()) if self._md else 0.05
            try:
                r, _, _ = select.select([self.fd], [], [], timeout)
            except (OSError, ValueError):
                return
            if r:
                try:
                    data = os.read(self.fd, 4096)
                except OSError:  # EIO: the driver closed its end; keep serving the next one
                    time.sleep(0.02)
                    continue
                buf += data
                *lines, buf = buf.split(scip.LF)
                for line in lines:
                    if line.strip():
                        self._handle(line.strip())
            now = time.monotonic()
            if self._md and now >= next_scan:
                self._send_md_scan()
                next_scan += period
                if next_scan < now:
                    next_scan = now + period
            elif not self._md:
                next_scan = now + period


def open_pty_device(**kw) -> tuple[ScipDevice, str]:
    """(device serving a new pty's master side, the slave tty's path). The device holds the slave open
    (so the tty lives while no driver has it) until `close()`."""
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    os.set_blocking(master, False)
    dev = ScipDevice(master, **kw)
    dev.held_fds.append(slave)
    return dev.start(), os.ttyname(slave)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo sim laser-device", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0: until Ctrl-C)")
    a = ap.parse_args(argv)
    from hilo.core.signals import stop_event_on_signals

    stop = stop_event_on_signals()  # SIGTERM as Ctrl-C: the device closed, exit 0
    dev, path = open_pty_device()
    print(path, flush=True)
    try:
        deadline = time.monotonic() + a.seconds if a.seconds > 0 else math.inf
        while time.monotonic() < deadline and not stop.wait(min(0.2, deadline - time.monotonic())):
            pass
    except KeyboardInterrupt:
        pass
    dev.close()
    return 0
