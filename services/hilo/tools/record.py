"""`hilo record -o FILE.mcap KEYEXPR... [--duration S]`: every sample of the key expressions into MCAP.

The Zenoh callback only stamps the receive time and appends the raw sample to a queue (callbacks
must return fast, and nothing is decoded or validated on that path); a writer thread turns the queue
into zstd chunks, closed by size and at least every `flush_period_s`, so a recorder killed with
SIGKILL leaves a file readable up to its last flushed chunk. SIGINT/SIGTERM (or the end of
--duration) drain the queue and close the file with its summary and indexes.

An existing FILE is refused (exit 2) unless --force; the file is opened before the bus, so a path
that cannot be written fails at once, in one line (exit 2: under `hilo launch`, not restarted).

`hilo record --repair FILE` rewrites a file cut short (by kill -9, power loss) whole, keeping the
original as FILE.bak; a complete file, or one that is not MCAP at all, is left as it is."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path

from hilo.core import messages as m
from hilo.core.bus import Bus, BusConfig, RawSample
from hilo.core.cli_args import key_expression
from hilo.core.signals import on_stop_signals
from hilo.tools.mcap_io import McapWriter, NotMcapError, repair

log = logging.getLogger(__name__)


@dataclass
class RecordConfig:
    #: Uncompressed bytes per chunk: mcap's default; ~50 chunks/s at 20 MB/s keeps index overhead small.
    chunk_size: int = 1 << 20
    #: Close the open chunk at least this often: bounds what a SIGKILL loses (the issue asks <= 1 s).
    flush_period_s: float = 0.5
    #: Samples queued ahead of the writer before new ones are dropped (and counted): 10 s at 20 kHz.
    max_queue: int = 200_000
    #: Seconds between progress lines in the log.
    progress_period_s: float = 5.0


@dataclass
class RecordStats:
    received: int = 0
    written: int = 0
    dropped: int = 0
    write_errors: int = 0
    bytes: int = 0
    duration_s: float = 0.0
    max_queue: int = 0

    @property
    def rate_hz(self) -> float:
        return self.written / self.duration_s if self.duration_s > 0 else 0.0


def open_recording(
    path: str | Path, keyexprs: list[str], config: RecordConfig, overwrite: bool = True
) -> McapWriter:
    """The recorder's MCAP file, its header and metadata on disk at once (even an early kill leaves a
    valid file). overwrite=False: FileExistsError where path exists."""
    w = McapWriter(
        path,
        chunk_size=config.chunk_size,
        flush_period_s=config.flush_period_s,
        metadata={"tool": "hilo record", "keyexprs": ",".join(keyexprs), "started_ns": str(m.now_ns())},
        overwrite=overwrite,
    )
    w.flush()
    return w


class Recorder:
    """Subscribes raw to key expressions and writes every sample to one MCAP file (`writer`: that
    file already opened by `open_recording`, else start() opens it, overwriting)."""

    def __init__(
        self,
        bus: Bus,
        path: str | Path,
        keyexprs: list[str],
        config: RecordConfig | None = None,
        writer: McapWriter | None = None,
    ):
        self.bus = bus
        self.path = Path(path)
        self.keyexprs = list(keyexprs)
        self.config = config or RecordConfig()
        self._queue: deque[tuple[RawSample, int]] = deque()
        self._dropped = 0
        self._drop_lock = threading.Lock()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._writer: McapWriter | None = writer
        self._subs: list = []
        self.stats = RecordStats()
        self.error = ""
        self._failed = False  # the file cannot be written (a full disk): nothing more is queued
        self._t_start = 0.0

    def _fail(self, what: str, e: Exception) -> None:
        if not self.error:
            log.error("%s failed: %s: samples from now on are dropped (counted)", what, e)
            self.error = f"{what}: {e!r}"
        self._failed = True

    # The hot path: runs on Zenoh's threads for every sample; no decoding, no locks unless dropping.
    def _on_sample(self, sample: RawSample) -> None:
        q = self._queue
        if len(q) < self.config.max_queue and not self._failed:
            q.append((sample, time.time_ns()))
        else:
            with self._drop_lock:
                self._dropped += 1

    def start(self) -> None:
        if self._writer is None:
            self._writer = open_recording(self.path, self.keyexprs, self.config)
        self._t_start = time.monotonic()
        self._thread = threading.Thread(target=self._write_loop, name="mcap-writer", daemon=True)
        self._thread.start()
        for k in self.keyexprs:
            self._subs.append(self.bus.subscribe_raw(k, self._on_sample))
        log.info("recording %s to %s", " ".join(self.keyexprs), self.path)

    def _write_loop(self) -> None:
        w = self._writer
        assert w is not None
        q = self._queue
        popleft = q.popleft
        written = 0
        nbytes = 0
        errors = 0
        peak = 0
        next_progress = time.monotonic() + self.config.progress_period_s
        while True:
            try:
                sample, t_ns = popleft()
            except IndexError:
                if self._closing.is_set():
                    break
                now = time.monotonic()
                try:
                    w.maybe_flush(now)
                except OSError as e:  # ENOSPC: the writer thread must live on to close the file
                    self._fail("flushing a chunk", e)
                if now >= next_progress:
                    next_progress = now + self.config.progress_period_s
                    log.info(
                        "received %d, written %d, dropped %d", written + self._dropped, written, self._dropped
                    )
                time.sleep(0.002)  # idle: nothing queued
                continue
            try:
                w.write(sample.key, sample.payload, sample.encoding, t_ns)
                written += 1
                nbytes += len(sample.payload)
            except Exception as e:  # e.g. disk full: count, say so once, keep the process alive to close
                errors += 1
                if isinstance(e, OSError):  # the disk: nothing more will be written
                    self._fail(f"writing {sample.key}", e)
                elif errors == 1:
                    log.exception("writing %s failed", sample.key)
                    self.error = self.error or repr(e)
            if written & 0x3FF == 0:
                peak = max(peak, len(q))
                self.stats.written = written
        self.stats.written = written
        self.stats.bytes = nbytes
        self.stats.write_errors = errors
        self.stats.max_queue = max(peak, self.stats.max_queue)

    def stop(self) -> RecordStats:
        """Stop receiving, write out what is queued, close the file with its summary."""
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # already gone with the session
                pass
        self._subs.clear()
        self._closing.set()
        if self._thread is not None:
            self._thread.join()
        if self._writer is not None:
            # A callback still in flight when the writer thread ended: write its sample here.
            while self._queue:
                sample, t_ns = self._queue.popleft()
                try:
                    self._writer.write(sample.key, sample.payload, sample.encoding, t_ns)
                    self.stats.written += 1
                    self.stats.bytes += len(sample.payload)
                except Exception:
                    self.stats.write_errors += 1
            try:
                self._writer.close()
            except OSError as e:  # the summary could not be written: the file reads up to its last chunk
                self._fail("closing the file", e)
        self.stats.duration_s = time.monotonic() - self._t_start
        self.stats.dropped = self._dropped
        self.stats.received = self.stats.written + self.stats.write_errors + self._dropped
        return self.stats


def _summary_line(path: Path, st: RecordStats) -> str:
    return (
        f"recorded {path}: received {st.received}, written {st.written}, dropped {st.dropped}, "
        f"write errors {st.write_errors}, {st.bytes / 1e6:.1f} MB in {st.duration_s:.1f} s "
        f"({st.rate_hz:.0f} msg/s), peak queue {st.max_queue}"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hilo record", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "keyexprs", nargs="*", type=key_expression, metavar="KEYEXPR", help="e.g. 'hilo/walker1/**'"
    )
    p.add_argument("-o", "--output", help="MCAP file to write (an existing one is refused without --force)")
    p.add_argument("--force", action="store_true", help="overwrite the -o file if it exists")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument(
        "--repair",
        metavar="FILE",
        help="rewrite a file cut short whole (the original kept as FILE.bak), then exit",
    )
    p.add_argument("--flush-period", type=float, default=RecordConfig.flush_period_s, help="seconds")
    p.add_argument("--chunk-size", type=int, default=RecordConfig.chunk_size, help="bytes")
    p.add_argument("--max-queue", type=int, default=RecordConfig.max_queue, help="samples")
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint (default: config)")
    p.add_argument("--zenoh-config", default=BusConfig.zenoh_config, help="Zenoh JSON5 config")
    p.add_argument("--json", action="store_true", help="end with the counts as one JSON line")
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if args.repair:
        try:
            res = repair(args.repair)
        except NotMcapError as e:
            print(f"hilo record: cannot repair: {e}; left as it is", file=sys.stderr)
            return 1
        except OSError as e:
            print(f"hilo record: cannot repair {args.repair}: {e.strerror or e}", file=sys.stderr)
            return 1
        if not res["replaced"]:
            print(f"{res['path']} is complete ({res['messages']} messages): nothing to repair, left as it is")
        else:
            print(
                f"repaired {res['path']}: {res['messages']} messages on {res['channels']} channels"
                + ("" if res["was_complete"] else f" (file was cut short: {res['tail']})")
                + f"; the original is kept as {res['backup']}"
            )
        if args.json:
            print(json.dumps(res))
        return 0
    if not args.output or not args.keyexprs:
        p.error("need -o FILE.mcap and at least one KEYEXPR (or --repair FILE)")

    out = Path(args.output)
    out_dir = out.resolve().parent
    if not out_dir.is_dir():
        p.error(f"{out_dir} is not a directory")
    if out.is_dir():
        print(f"hilo record: cannot write {out}: it is a directory", file=sys.stderr)
        return 2
    from hilo.core.bus import keyexpr_intersects

    for i, a in enumerate(args.keyexprs):  # each valid already (key_expression)
        for b in args.keyexprs[i + 1 :]:
            if keyexpr_intersects(a, b):
                log.warning("%s and %s overlap: keys matching both are recorded twice", a, b)
    cfg = RecordConfig(chunk_size=args.chunk_size, flush_period_s=args.flush_period, max_queue=args.max_queue)
    stop = threading.Event()

    def on_signal(name: str) -> None:
        log.info("%s: closing %s", name, args.output)
        stop.set()

    # The file before the bus: a path that cannot be written fails here, before anything is subscribed.
    try:
        writer = open_recording(out, args.keyexprs, cfg, overwrite=args.force)
    except FileExistsError:
        print(f"hilo record: {out} exists; pass --force to overwrite it", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"hilo record: cannot write {out}: {e.strerror or e}", file=sys.stderr)
        return 2
    on_stop_signals(on_signal)
    try:
        bus = Bus(BusConfig(zenoh_config=args.zenoh_config, connect=list(args.connect)), service="record")
    except Exception as e:  # a bad Zenoh config or endpoint: nothing was recorded, leave no file
        writer.close()
        out.unlink(missing_ok=True)
        print(f"hilo record: cannot open the bus: {e}", file=sys.stderr)
        return 1
    rec = Recorder(bus, out, args.keyexprs, cfg, writer=writer)
    try:
        rec.start()
        print(f"recording {' '.join(args.keyexprs)} -> {args.output}", file=sys.stderr, flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set():
            left = 1.0 if deadline is None else min(1.0, deadline - time.monotonic())
            if left <= 0:
                break
            stop.wait(left)
    finally:
        try:
            st = rec.stop()
        finally:
            bus.close()
    line = _summary_line(rec.path, st)
    log.info("%s", line)
    print(line)
    if args.json:
        print(json.dumps({**asdict(st), "rate_hz": st.rate_hz, "path": str(rec.path), "error": rec.error}))
    return 0 if not rec.error else 1


if __name__ == "__main__":
    raise SystemExit(main())
