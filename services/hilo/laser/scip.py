"""SCIP 2.0, the serial protocol of Hokuyo's URG/UBG scanners (the rollator's UBG-04LX-F01), as pure
functions: no device, no bus. `hilo.laser.service` drives a real sensor with them and
`hilo.laser.emulator` plays the sensor's side of the same wire.

The wire, as the protocol specification gives it:
- A command is ASCII ending in LF: two letters, fixed-width decimal parameters, optionally
  ``;string`` (echoed back, ignored here).
- A response is lines ending in LF, closed by an empty line: the command echoed, a status line
  (two characters and their checksum; ``00`` is success, ``99`` is a scan of a running MD), then the
  data lines.
- Every data line is at most 64 characters followed by one checksum character: the low 6 bits of
  the sum of the line's bytes, plus 0x30.
- Numbers are encoded 6 bits per character (value + 0x30), most significant first: 2 characters
  for MS/GS ranges, 3 for MD/GD ranges (up to 262143 mm), 4 for the device's millisecond timestamp,
  which wraps at 2^24 ms (4.7 h).
- Parameter lines of PP/VV/II read ``LABEL:value;c``. The checksum ``c`` covers ``LABEL:value``.
  `parse_info` also accepts it computed with the ``;``: that is not the specification's reading,
  and it costs nothing to accept.

Ranges below the device's DMIN are error codes (no echo, too strong a reflection, ...): `ranges_m`
turns them into NaN. Ranges beyond DMAX become inf. Sensing reads both as a beam without a return
(`hilo.algorithms.legtracking.scan`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LF = b"\n"
LINE_MAX = 64  # data characters per line, before the checksum
TIMESTAMP_WRAP_MS = 1 << 24
STATUS_OK = b"00"
STATUS_SCAN = b"99"  # each scan of a running MD


class ScipError(ValueError):
    """A response that does not follow the protocol: `kind` names the fault for the health counters."""

    def __init__(self, kind: str, detail: str):
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


def checksum(data: bytes) -> int:
    return (sum(data) & 0x3F) + 0x30


def with_checksum(data: bytes) -> bytes:
    return data + bytes([checksum(data)])


def encode(value: int, width: int) -> bytes:
    if not 0 <= value < 1 << (6 * width):
        raise ValueError(f"{value} does not fit {width} SCIP characters")
    return bytes(((value >> (6 * (width - 1 - i))) & 0x3F) + 0x30 for i in range(width))


def decode(chars: bytes) -> int:
    v = 0
    for c in chars:
        v = (v << 6) | ((c - 0x30) & 0x3F)
    return v


def decode_array(chars: bytes, width: int) -> np.ndarray:
    """Concatenated `width`-character numbers -> int64 array (vectorised: 682 beams per scan)."""
    if len(chars) % width:
        raise ScipError("length", f"{len(chars)} data characters are not a whole number of {width}")
    a = (np.frombuffer(chars, dtype=np.uint8).astype(np.int64) - 0x30).reshape(-1, width)
    out = np.zeros(len(a), dtype=np.int64)
    for i in range(width):
        out = (out << 6) | (a[:, i] & 0x3F)
    return out


def encode_array(values: np.ndarray, width: int) -> bytes:
    v = np.asarray(values, dtype=np.int64)
    if v.size and (v.min() < 0 or v.max() >= 1 << (6 * width)):
        raise ValueError(f"values outside {width}-character SCIP range")
    cols = [((v >> (6 * (width - 1 - i))) & 0x3F) + 0x30 for i in range(width)]
    return np.stack(cols, axis=1).astype(np.uint8).tobytes()


def data_lines(payload: bytes) -> list[bytes]:
    """Split encoded data into protocol lines of at most 64 characters, each with its checksum."""
    return [with_checksum(payload[i : i + LINE_MAX]) for i in range(0, len(payload), LINE_MAX)]


def strip_checksum(line: bytes) -> bytes:
    """A data line without its checksum character; raises ScipError('checksum') when it does not add up."""
    if len(line) < 2:
        raise ScipError("length", f"line {line!r} too short to carry a checksum")
    body, c = line[:-1], line[-1]
    if checksum(body) != c:
        raise ScipError("checksum", f"line {body[:16]!r}... sums to {chr(checksum(body))!r}, not {chr(c)!r}")
    return body


# ---------------------------------------------------------------------------------------- commands


def cmd_md(first: int, last: int, cluster: int = 1, interval: int = 0, scans: int = 0) -> bytes:
    """Continuous 3-character ranges from step `first` to `last`; scans=0: until QT."""
    return f"MD{first:04d}{last:04d}{cluster:02d}{interval:1d}{scans:02d}".encode() + LF


def cmd_gd(first: int, last: int, cluster: int = 1) -> bytes:
    return f"GD{first:04d}{last:04d}{cluster:02d}".encode() + LF


def cmd(name: str) -> bytes:
    """A parameterless command: SCIP2.0, VV, PP, II, BM, QT, RS."""
    return name.encode() + LF


# --------------------------------------------------------------------------------------- responses


class ResponseReader:
    """Bytes from the device in, whole responses out: each a list of lines (without LF), the empty
    line that closes it dropped. Partial lines wait for the next `feed`."""

    def __init__(self, max_buffer: int = 1 << 20):
        self._buf = b""
        self._lines: list[bytes] = []
        self.max_buffer = max_buffer

    def feed(self, data: bytes) -> list[list[bytes]]:
        self._buf += data
        out = []
        *lines, self._buf = self._buf.split(LF)
        for line in lines:
            line = line.rstrip(b"\r")  # some firmware (and terminals) send CR LF
            if line:
                self._lines.append(line)
            elif self._lines:
                out.append(self._lines)
                self._lines = []
        if len(self._buf) > self.max_buffer:  # garbage without a line end: not a SCIP device
            self._buf = b""
            raise ScipError("overflow", f"over {self.max_buffer} bytes without a line end")
        return out

    def reset(self) -> None:
        self._buf, self._lines = b"", []


def status_of(response: list[bytes]) -> bytes:
    """The two status characters of a response (checked against their checksum)."""
    if len(response) < 2:
        raise ScipError("short", f"response {response[:1]!r} has no status line")
    line = response[1]
    if len(line) != 3:  # SCIP 2.0 status: two characters and their checksum, always
        raise ScipError("status", f"status line {line!r}")
    return strip_checksum(line)


def parse_info(response: list[bytes]) -> dict[str, str]:
    """The ``LABEL:value;c`` lines of a PP, VV or II response."""
    out = {}
    for line in response[2:]:
        if len(line) < 3 or line[-2:-1] != b";":
            raise ScipError("info", f"parameter line {line!r}")
        body, c = line[:-2], line[-1]
        if c not in (checksum(body), checksum(body + b";")):
            raise ScipError("checksum", f"parameter line {line!r}")
        label, _, value = body.decode("ascii", "replace").partition(":")
        out[label] = value
    return out


@dataclass(frozen=True)
class SensorParams:
    """The PP response: what this sensor measures, and where its steps point."""

    model: str
    dmin_mm: int
    dmax_mm: int
    ares: int  # steps per full turn
    amin: int  # first measurable step
    amax: int  # last
    afrt: int  # the step that looks straight ahead
    scan_rpm: int

    @classmethod
    def from_info(cls, info: dict[str, str]) -> SensorParams:
        try:
            return cls(info.get("MODL", ""), int(info["DMIN"]), int(info["DMAX"]), int(info["ARES"]),
                       int(info["AMIN"]), int(info["AMAX"]), int(info["AFRT"]), int(info["SCAN"]))  # fmt: skip
        except (KeyError, ValueError) as e:
            raise ScipError("info", f"PP response lacks or garbles {e}") from None

    @property
    def angle_increment(self) -> float:
        return 2 * np.pi / self.ares

    def angle_of(self, step):  # a step number, or an array of them
        return (step - self.afrt) * self.angle_increment

    @property
    def scan_time_s(self) -> float:
        return 60.0 / self.scan_rpm


@dataclass(frozen=True)
class Measurement:
    """One scan of an MD/GD response: the device's timestamp (ms, wrapping at 2^24) and the raw
    values (mm, or error codes below DMIN) of the steps asked for."""

    timestamp_ms: int
    values_mm: np.ndarray
    scans_left: int  # MD's remaining-scan count, as echoed (0 on GD and on an endless MD)


def parse_measurement(response: list[bytes], width: int = 3) -> Measurement:
    """An MD scan (status 99) or a GD reply (status 00): echo, status, timestamp, data lines."""
    echo = response[0]
    status = status_of(response)
    if status not in (STATUS_OK, STATUS_SCAN):
        raise ScipError(
            "status", f"{echo[:2].decode(errors='replace')} status {status.decode(errors='replace')}"
        )
    if len(response) < 4:
        raise ScipError("short", f"measurement with {len(response)} lines")
    ts = strip_checksum(response[2])
    if len(ts) != 4:
        raise ScipError("length", f"timestamp {ts!r}")
    payload = b"".join(strip_checksum(line) for line in response[3:])
    left = int(echo[13:15]) if echo[:2] == b"MD" and len(echo) >= 15 and echo[13:15].isdigit() else 0
    return Measurement(decode(ts), decode_array(payload, width), left)


def ranges_m(values_mm: np.ndarray, dmin_mm: int, dmax_mm: int) -> np.ndarray:
    """Raw values -> metres as LaserScan carries them: error codes (below DMIN) NaN, beyond DMAX inf."""
    r = values_mm.astype(np.float32) / 1000.0
    r[values_mm < dmin_mm] = np.nan
    r[values_mm > dmax_mm] = np.inf
    return r


class TimestampMapper:
    """Device milliseconds -> host nanoseconds, on the clock the receipts are read from (the laser
    service reads the monotonic one: a wall-clock step must not sit in the window). The 24-bit counter
    is unwrapped, and the offset is the smallest (receive time - device time) of the last `window`
    scans: transfer only ever delays a scan, so the minimum is the one least delayed, and a sliding
    window follows the two clocks' drift (tens of ppm). Scans read together are stamped together
    (`stamp_batch`), on the offset of the last of them. While the window is young its minimum can still
    drop by more than a scan period from one read to the next (the first scan read 40 ms late, the next
    on time: stamps 40 then 41 ms, or before the first), which sensing reads as a scan too close to (or
    before) the last: the tracker's velocity jumps, or the scan is dropped. So every stamp is at least
    half its device interval (and 1 ms) after the last. The price: after such a late first read a stamp
    can lead its receipt, by at most that lateness, shrinking by half an interval per scan; the bus takes
    stamps up to 0.5 s ahead. Capping the lead instead gave steps of 0.1 ms, the very jump this floor is
    for.
    """

    def __init__(self, window: int = 200):
        self.window = window
        self._wraps = 0
        self._last_ms: int | None = None
        self._offsets: list[int] = []
        self._last_ns: int | None = None
        self._last_t_ns: int | None = None

    def reset(self) -> None:
        self.__init__(self.window)

    def stamp_ns(self, device_ms: int, received_ns: int) -> int:
        return self.stamp_batch([device_ms], received_ns)[0]

    def stamp_batch(self, device_ms: list[int], received_ns: int) -> list[int]:
        """Stamps of the scans read together at `received_ns`, in the order sent. All their offsets
        join the window first: the last of them was read the least late, so the earlier ones take its
        offset and keep their device spacing. Stamped one by one, scans piled up by a stall at start
        took the first one's offset (its whole wait) and the floor stacked the rest after it: 36 scans
        read after a 1 s stall led their read by 0.47 s, 3 s of them by 1.5 s (the bus drops a
        stamp 0.5 s ahead)."""
        if not device_ms:
            return []
        ts = []
        for ms in device_ms:
            if self._last_ms is not None and ms < self._last_ms - TIMESTAMP_WRAP_MS // 2:
                self._wraps += 1
            self._last_ms = ms
            t_ns = (ms + self._wraps * TIMESTAMP_WRAP_MS) * 1_000_000
            ts.append(t_ns)
            self._offsets.append(received_ns - t_ns)
        del self._offsets[: max(0, len(self._offsets) - self.window)]
        offset = min(self._offsets)
        out = []
        for t_ns in ts:
            stamp = t_ns + offset
            if self._last_ns is not None and self._last_t_ns is not None:
                stamp = max(stamp, self._last_ns + max(1_000_000, (t_ns - self._last_t_ns) // 2))
            self._last_ns, self._last_t_ns = stamp, t_ns
            out.append(stamp)
        return out
