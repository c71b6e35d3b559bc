"""`hilo laser`: the rollator's 2D laser (Hokuyo UBG-04LX-F01, SCIP 2.0 over USB) onto the bus.

It publishes `hilo/<robot>/scan` as `hilo sim walker` does, so that `hilo sensing` runs unchanged on
the robot. At start, and after every reconnection: QT (stops an MD left running), SCIP2.0 (switches a
sensor booted in SCIP 1.1), PP (the sensor's own geometry: its steps, front step, range limits and
scan speed), then MD, continuous ranges of the configured steps (default: all of them); QT again when
it stops or loses the sensor.

Each scan's source stamp is its first beam's time on the host clock. The sensor stamps a scan with
its millisecond clock at step 0 and sends it after the last step; the driver unwraps that clock and
maps it with the smallest (arrival - sweep - device time) of the recent scans
(`scip.TimestampMapper`), then adds the steps before the first one measured. Ranges below the sensor's DMIN are its error codes and go out as NaN,
beyond DMAX as inf: sensing reads both as no return. A scan whose lines do not add up (checksum,
length, status) is dropped and counted by kind in the health message; a sensor that goes silent
for `timeout_s`, or a device that disappears (USB unplugged), is reopened every `reopen_s`, the health
state degraded and naming the fault, until scans flow again. The service never exits on a sensor fault."""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import sys
import threading
import time
from dataclasses import dataclass

from hilo.algorithms.legtracking.scan import ScanGeometry
from hilo.core import keys
from hilo.core import messages as m
from hilo.core.service import Service, ServiceConfig, run
from hilo.laser import scip

log = logging.getLogger(__name__)


@dataclass
class LaserConfig(ServiceConfig):
    port: str = "/dev/ttyACM0"  # the UBG-04LX-F01 is a USB CDC-ACM device (its baud rate is moot)
    frame_id: str = "laser"
    #: Steps to measure (None: the sensor's AMIN / AMAX). Sensing expects the whole field of view.
    first_step: int | None = None
    last_step: int | None = None
    timeout_s: float = 1.0  # no scan for this long: the sensor is reopened
    reopen_s: float = 1.0  # between attempts to open it
    reply_timeout_s: float = 2.0  # for each set-up command's reply


class LaserService(Service):
    """The 2D laser driver: SCIP 2.0 sensor -> LaserScan on `scan`."""

    name = "laser"
    config_type = LaserConfig

    def __init__(self, config: LaserConfig, bus):
        super().__init__(config, bus)
        self.cfg = config
        self.scans = 0
        self.params: scip.SensorParams | None = None
        self.state = "starting"
        self.last_error = ""
        self._fd = -1
        self._reader = scip.ResponseReader()
        self._stamps = scip.TimestampMapper()
        self._last_scan = 0.0
        self.last_status = ""  # the sensor's last non-scan status on MD (hardware trouble, ...)
        self._pending: list[list[bytes]] = []
        self._sweep_ns = self._first_ns = 0
        self._thread = threading.Thread(target=self._loop, name="laser", daemon=True)

    def start(self) -> None:
        self.pub = self.bus.publisher(self.key(keys.SCAN), frame_id=self.cfg.frame_id)
        self._thread.start()

    # -- the device --------------------------------------------------------------------------------
    def _open(self) -> None:
        import termios
        import tty

        fd = os.open(self.cfg.port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            termios.tcflush(fd, termios.TCIOFLUSH)
        except termios.error:
            log.debug("%s is not a tty", self.cfg.port)
        self._fd = fd
        self._reader.reset()
        self._stamps.reset()
        self._pending = []

    def _send(self, command: bytes) -> None:
        os.write(self._fd, command)

    def _read(self, timeout_s: float) -> list[list[bytes]]:
        if self._pending:  # responses that came with an earlier set-up reply
            out, self._pending = self._pending, []
            return out
        r, _, _ = select.select([self._fd], [], [], timeout_s)
        if not r:
            return []
        data = os.read(self._fd, 65536)  # OSError (EIO) when the device is gone
        if not data:
            raise ConnectionError("end of stream")
        return self._reader.feed(data)

    def _ask(self, command: bytes, ok: tuple[bytes, ...] | None = (scip.STATUS_OK,)) -> list[bytes]:
        """Send one set-up command and wait for its reply, whose status must be in `ok` (None: any).
        Scans of an MD still running are skipped; what came after the reply is kept for later."""
        self._send(command)
        name = command[:2]
        deadline = time.monotonic() + self.cfg.reply_timeout_s
        while time.monotonic() < deadline and not self.stop_event.is_set():
            responses = self._read(min(0.1, max(0.0, deadline - time.monotonic())))
            for k, resp in enumerate(responses):
                if resp[0][:2] == name or resp[0] == command.strip():
                    self._pending = responses[k + 1 :] + self._pending
                    if ok is not None and (status := scip.status_of(resp)) not in ok:
                        raise scip.ScipError(
                            "status", f"{command.strip().decode()} answered status {status!r}"
                        )
                    return resp
        raise TimeoutError(f"no reply to {command.strip().decode()} within {self.cfg.reply_timeout_s} s")

    def _set_up(self) -> None:
        self._open()
        # QT first: it stops an MD an earlier session left running (the sensor answers nothing else
        # while it streams). Then SCIP2.0, which switches a URG booted in SCIP 1.1 and which a
        # SCIP 2.0 sensor answers with a status of its own (0E: already in SCIP 2.0): any status.
        try:
            self._ask(scip.cmd("QT"), ok=None)
        except TimeoutError:
            pass  # a SCIP 1.1 sensor may not answer QT
        self._ask(scip.cmd("SCIP2.0"), ok=None)
        pp = self._ask(scip.cmd("PP"))
        p = scip.SensorParams.from_info(scip.parse_info(pp))
        if p.ares <= 0 or p.scan_rpm <= 0:
            raise scip.ScipError("info", f"PP gives ARES {p.ares}, SCAN {p.scan_rpm}")
        first = p.amin if self.cfg.first_step is None else self.cfg.first_step
        last = p.amax if self.cfg.last_step is None else self.cfg.last_step
        if not p.amin <= first <= last <= p.amax:
            raise ValueError(f"steps {first}..{last} outside the sensor's {p.amin}..{p.amax}")
        self.params, self._first, self._last = p, first, last
        step_ns = 1e9 * p.scan_time_s / p.ares
        # the sensor stamps a scan at its step 0 (SCIP 2.0 specification, "Time Stamp") and sends it
        # once its last step is measured: no scan arrives earlier than this after its stamp
        self._sweep_ns, self._first_ns = int((last + 1) * step_ns), int(first * step_ns)
        expected = ScanGeometry.hokuyo_ubg04lx()
        n = last - first + 1
        if n != expected.n_beams or not math.isclose(p.angle_of(first), expected.angle_min, abs_tol=1e-6):
            log.warning("%s gives %d beams from %.4f rad; sensing expects the UBG-04LX-F01's %d from %.4f rad "
                        "(set its scan geometry to match)", p.model, n, p.angle_of(first), expected.n_beams,
                        expected.angle_min)  # fmt: skip
        self._ask(scip.cmd_md(first, last))
        log.info("%s on %s: steps %d..%d (%d beams), %.1f ms per scan, ranges %d-%d mm", p.model, self.cfg.port,
                 first, last, n, 1000 * p.scan_time_s, p.dmin_mm, p.dmax_mm)  # fmt: skip
        self._last_scan = time.monotonic()

    def _message(self, meas: scip.Measurement) -> m.LaserScan:
        p = self.params
        scan = m.LaserScan(
            angle_min=p.angle_of(self._first), angle_max=p.angle_of(self._last), angle_increment=p.angle_increment,
            time_increment=p.scan_time_s / p.ares, scan_time=p.scan_time_s,
            range_min=p.dmin_mm / 1000.0, range_max=p.dmax_mm / 1000.0,
        )  # fmt: skip
        scan.ranges.extend(scip.ranges_m(meas.values_mm, p.dmin_mm, p.dmax_mm).tolist())
        return scan

    def _stamps_of(
        self, batch: list[scip.Measurement], received_mono_ns: int, wall_offset_ns: int
    ) -> list[int]:
        """Source stamps (wall clock, ns) of the scans read together: the stamp of each one's first beam
        (as LaserScan's time_increment counts from it), the host time of the sensor's step-0 stamp from
        the read less the sweep, plus the steps before `first`.

        The sensor's clock is mapped onto the monotonic clock (`received_mono_ns`: when they were read),
        then shifted to the wall clock by `wall_offset_ns` (time_ns - monotonic_ns, read then): a
        wall-clock step (NTP at boot) moves the stamps with it at once, where an offset learnt against
        wall-clock receipts kept the old clock for the mapper's whole window (5.6 s: every forecast
        judged stale by the planner). Not capped at the read: the mapper keeps each stamp half a scan
        after the last, and a cap undid that (after a late first read, three scans read at once came
        out 2.65, 0 and 0 ms apart, and sensing dropped two)."""
        device_ms = [meas.timestamp_ms for meas in batch]
        step0 = self._stamps.stamp_batch(device_ms, received_mono_ns - self._sweep_ns)
        return [s + self._first_ns + wall_offset_ns for s in step0]

    def _stream(self) -> None:
        n_expected = self._last - self._first + 1
        while not self.stop_event.is_set():
            responses = self._read(0.1)
            received_mono_ns = time.monotonic_ns()
            wall_offset_ns = time.time_ns() - received_mono_ns
            batch = []
            for resp in responses:
                if resp[0][:2] != b"MD":
                    continue  # a late reply to a set-up command
                try:
                    meas = scip.parse_measurement(resp)
                    if len(meas.values_mm) != n_expected:
                        raise scip.ScipError("length", f"{len(meas.values_mm)} beams, not {n_expected}")
                except scip.ScipError as e:
                    self.counters.drop(f"scip_{e.kind}", e.detail, self.pub.key)
                    if e.kind == "status":  # 21-49 stopped to check an error, 50-97 hardware trouble
                        self.last_status = e.detail
                    continue
                batch.append(meas)
            for meas, stamp in zip(
                batch, self._stamps_of(batch, received_mono_ns, wall_offset_ns), strict=True
            ):
                self.pub.put(self._message(meas), source_stamp_ns=stamp)
                self.scans += 1
                self._last_scan = time.monotonic()
                if self.state != "ok":
                    if self.last_error:
                        log.info("laser on %s: scanning again after %s", self.cfg.port, self.last_error)
                    self.state, self.last_error, self.last_status = "ok", "", ""
            if time.monotonic() - self._last_scan > self.cfg.timeout_s:
                why = f" (the sensor's last status: {self.last_status})" if self.last_status else ""
                raise TimeoutError(f"no scan for {self.cfg.timeout_s} s{why}")

    def _quit(self) -> None:
        """Laser off (the sensor stops streaming) and the port closed."""
        if self._fd < 0:
            return
        with contextlib.suppress(OSError):  # the device may be gone already
            self._send(scip.cmd("QT"))
        with contextlib.suppress(OSError):
            os.close(self._fd)
        self._fd = -1

    def _loop(self) -> None:
        while not self.stop_event.is_set():
            try:
                self._set_up()
                self._stream()
            except Exception as e:  # noqa: BLE001 - whatever the sensor does, the driver reopens it
                error = f"{type(e).__name__}: {e}"
                if not isinstance(e, (OSError, TimeoutError, ValueError)):  # ScipError is a ValueError
                    log.exception("laser on %s: unexpected failure", self.cfg.port)
                elif error != self.last_error:  # once per kind of failure, not once per attempt
                    log.warning(
                        "laser on %s: %s; reopening every %.1f s", self.cfg.port, error, self.cfg.reopen_s
                    )
                self.state, self.last_error = "error", error
            finally:
                self._quit()  # also on stop: the laser goes off
            self.stop_event.wait(self.cfg.reopen_s)

    # -- lifecycle ---------------------------------------------------------------------------------
    def health_state(self) -> tuple[int, str]:
        detail = f"{self.scans} scans"
        if self.params is not None:
            detail += f" from {self.params.model}"
        stale = time.monotonic() - self._last_scan > self.cfg.timeout_s
        if not self._thread.is_alive() and not self.stop_event.is_set():
            return (
                m.health_pb2.SERVICE_STATE_DEGRADED,
                f"{detail}; the driver thread ended: {self.last_error}",
            )
        if self.state == "ok" and not stale:
            return m.health_pb2.SERVICE_STATE_OK, detail
        if self.state == "starting":
            return m.health_pb2.SERVICE_STATE_STARTING, f"opening {self.cfg.port}"
        why = self.last_error or f"no scan for over {self.cfg.timeout_s} s"
        if self.last_status and self.last_status not in why:  # a timeout's error names it already
            why += f"; the sensor's last status: {self.last_status}"
        return m.health_pb2.SERVICE_STATE_DEGRADED, f"{detail}; no sensor: {why}"

    def stop(self) -> None:
        self.stop_event.set()  # also when run() ends through an exception, not a signal
        if self._thread.is_alive():
            self._thread.join(2.0)  # its loop sends QT and closes the port on the way out


def main(argv: list[str] | None = None) -> int:
    return run(LaserService, argv)


if __name__ == "__main__":
    sys.exit(main())
