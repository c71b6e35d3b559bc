"""Monitors that attach to any key expression: `hilo list`, `hilo echo`, `hilo hz`.

The type of every sample comes from its encoding, so nothing needs to be told what a key carries."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import threading
import time
from collections import defaultdict, deque
from dataclasses import dataclass, field

from google.protobuf import json_format, text_format

from hilo.core import keys
from hilo.core import messages as m
from hilo.core.bus import Bus, BusConfig, RawSample
from hilo.core.cli_args import key_expression
from hilo.core.report import format_table
from hilo.core.signals import stop_event_on_signals


def _bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint (default: the config's)")
    p.add_argument("--zenoh-config", default="peer.json5", help="Zenoh JSON5 config in deploy/zenoh/")


def _open(args, service: str) -> Bus:
    return Bus(
        BusConfig(zenoh_config=args.zenoh_config, connect=args.connect), robot="monitor", service=service
    )


def _stop_event() -> threading.Event:
    return stop_event_on_signals()


# ---------------------------------------------------------------------------------------------- echo
def main_echo(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hilo echo", description="Print decoded messages of a key expression.")
    p.add_argument("keyexpr", type=key_expression, help="e.g. hilo/walker1/human or hilo/walker1/**")
    p.add_argument("--json", action="store_true", help="one JSON object per line: key, type, message")
    p.add_argument("--count", type=int, default=0, help="stop after N messages (0: run until Ctrl-C)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: no limit)")
    p.add_argument("--no-arrays", action="store_true", help="elide long repeated fields (scans, rollouts)")
    _bus_args(p)
    args = p.parse_args(argv)
    stop = _stop_event()
    printed = 0
    bad: dict[str, int] = defaultdict(int)
    lock = threading.Lock()

    def on_sample(s: RawSample) -> None:
        nonlocal printed
        try:
            msg = m.decode(s.payload, s.encoding)
        except m.InvalidMessage as e:
            with lock:
                bad[e.kind] += 1
                if bad[e.kind] == 1:
                    print(f"[{s.key}] undecodable sample ({e}); counting, not printing", file=sys.stderr)
            return
        if args.no_arrays:
            for f, v in msg.ListFields():
                if f.is_repeated and len(v) > 8:
                    msg.ClearField(f.name)
        with lock:
            if stop.is_set():
                return
            try:
                if args.json:
                    body = json_format.MessageToDict(msg, preserving_proto_field_name=True)
                    line = json.dumps({"key": s.key, "type": msg.DESCRIPTOR.full_name, "message": body})
                    print(line, flush=True)
                else:
                    text = text_format.MessageToString(msg, as_one_line=False)
                    print(f"--- {s.key} ({msg.DESCRIPTOR.full_name})\n{text}", end="", flush=True)
            except BrokenPipeError:  # `hilo echo ... | head -n 3`: the reader is gone, so is the point
                # stdout onto /dev/null: the interpreter's own flush at exit must not raise again
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                stop.set()
                return
            printed += 1
            if args.count and printed >= args.count:
                stop.set()

    with _open(args, "echo") as bus:
        bus.subscribe_raw(args.keyexpr, on_sample)
        stop.wait(args.duration or None)
    if bad:
        print(f"dropped undecodable samples: {dict(bad)}", file=sys.stderr)
    return 0


# ------------------------------------------------------------------------------------------------ hz
@dataclass
class KeyStats:
    type_name: str = "?"
    arrivals: deque = field(default_factory=lambda: deque(maxlen=10_000))  # monotonic s
    latency_ms: deque = field(default_factory=lambda: deque(maxlen=10_000))  # now - source stamp
    hop_ms: deque = field(default_factory=lambda: deque(maxlen=10_000))  # now - publish stamp
    total: int = 0
    bad: int = 0


def _percentile(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    xs = sorted(xs)
    i = min(len(xs) - 1, max(0, round(q / 100 * (len(xs) - 1))))
    return xs[i]


class RateMeter:
    """Per key: rate, jitter of the inter-arrival times, latency from the source and publish stamps."""

    def __init__(self, window_s: float = 5.0):
        self.window_s = window_s
        self.stats: dict[str, KeyStats] = defaultdict(KeyStats)
        self._lock = threading.Lock()

    def on_sample(self, s: RawSample) -> None:
        now_mono = time.monotonic()
        now_wall = m.now_ns()
        with self._lock:
            st = self.stats[s.key]
            st.total += 1
            st.arrivals.append(now_mono)
            try:
                msg = m.decode(s.payload, s.encoding)
                st.type_name = msg.DESCRIPTOR.full_name
                if msg.header.source_stamp_ns:
                    st.latency_ms.append((now_wall - msg.header.source_stamp_ns) / 1e6)
                if msg.header.publish_stamp_ns:
                    st.hop_ms.append((now_wall - msg.header.publish_stamp_ns) / 1e6)
            except m.InvalidMessage:
                st.bad += 1

    def rows(self) -> list[dict]:
        now = time.monotonic()
        out = []
        with self._lock:
            for k, st in sorted(self.stats.items()):
                arr = [t for t in st.arrivals if now - t <= self.window_s]
                n = len(arr)
                gaps = [b - a for a, b in zip(arr, arr[1:], strict=False)]
                rate = (n - 1) / (arr[-1] - arr[0]) if n >= 2 and arr[-1] > arr[0] else 0.0
                lat = list(st.latency_ms)[-n:] if n else []
                hop = list(st.hop_ms)[-n:] if n else []
                out.append(
                    {
                        "key": k,
                        "type": st.type_name,
                        "rate_hz": rate,
                        "jitter_ms": statistics.pstdev(gaps) * 1e3 if len(gaps) >= 2 else float("nan"),
                        "latency_p50_ms": _percentile(lat, 50),
                        "latency_p99_ms": _percentile(lat, 99),
                        "hop_p50_ms": _percentile(hop, 50),
                        "count": st.total,
                        "bad": st.bad,
                    }
                )
        return out


def main_hz(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="hilo hz",
        description="Per key: rate, jitter of inter-arrival times, latency from the source stamp "
        "(the measurement's time) and from the publish stamp (the last hop).",
    )
    p.add_argument("keyexpr", type=key_expression)
    p.add_argument("--window", type=float, default=5.0, help="seconds of history per figure")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: run until Ctrl-C)")
    p.add_argument("--period", type=float, default=1.0, help="seconds between printed tables")
    p.add_argument("--json", action="store_true", help="end with one JSON line of the last figures")
    _bus_args(p)
    args = p.parse_args(argv)
    stop = _stop_event()
    meter = RateMeter(args.window)
    t_end = time.monotonic() + args.duration if args.duration else float("inf")
    cols = [
        "key",
        "type",
        "rate_hz",
        "jitter_ms",
        "latency_p50_ms",
        "latency_p99_ms",
        "hop_p50_ms",
        "count",
        "bad",
    ]
    with _open(args, "hz") as bus:
        bus.subscribe_raw(args.keyexpr, meter.on_sample)
        while not stop.is_set() and time.monotonic() < t_end:
            stop.wait(min(args.period, max(0.0, t_end - time.monotonic())))
            rows = meter.rows()
            print(time.strftime("%H:%M:%S"), f"{args.keyexpr}:", file=sys.stdout)
            print(format_table(rows, cols) if rows else "(no samples yet)", flush=True)
    if args.json:
        from hilo.core.report import emit, run_info

        metrics = {
            r["key"]: {
                "rate_hz_ratio": r["rate_hz"],  # Hz has no unit suffix of its own in the convention
                "jitter_ms": r["jitter_ms"],
                "latency_p50_ms": r["latency_p50_ms"],
                "latency_p99_ms": r["latency_p99_ms"],
                "messages_count": r["count"],
                "bad_count": r["bad"],
            }
            for r in meter.rows()
        }
        emit(metrics, run_info({"keyexpr": args.keyexpr, "window_s": args.window}), as_json=True, text="")
    return 0


# ---------------------------------------------------------------------------------------------- list
def main_list(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="hilo list", description="Live keys with their types, rates and the services publishing them."
    )
    p.add_argument("keyexpr", nargs="?", type=key_expression, default=f"{keys.PREFIX}/**")
    p.add_argument(
        "--duration", type=float, default=2.0, help="seconds to listen (health comes once a second)"
    )
    p.add_argument("--json", action="store_true", help="one JSON object of keys and services")
    _bus_args(p)
    args = p.parse_args(argv)
    stop = _stop_event()  # Ctrl-C ends the listening early, with the table so far
    meter = RateMeter(window_s=args.duration)
    publishers: dict[str, set[str]] = defaultdict(set)
    lock = threading.Lock()

    def on_health(s: RawSample) -> None:
        """Who publishes what, from the services' health messages."""
        if "/health/" in s.key:
            try:
                h = m.decode(s.payload, s.encoding, m.Health)
                robot, _ = keys.split(s.key)
            except (m.InvalidMessage, ValueError):  # not a health sample, or a key outside hilo's space
                return
            with lock:
                for k in h.rate_out_hz:
                    publishers[k].add(h.service)

    def on_sample(s: RawSample) -> None:
        meter.on_sample(s)
        on_health(s)

    # the services of the robots the key expression names (hilo/<robot>/...: its robot chunk)
    parts = args.keyexpr.split("/")
    robot_part = parts[1] if len(parts) > 1 and parts[0] == keys.PREFIX and parts[1] != "**" else None
    alive_expr = keys.alive_all() if robot_part is None else keys.alive_all(robot_part)
    tokens: set[str] = set()

    def on_alive(key: str, up: bool) -> None:
        with lock:
            (tokens.add if up else tokens.discard)(key)

    with _open(args, "list") as bus:
        bus.subscribe_raw(args.keyexpr, on_sample)
        # Health is what tells who publishes what; listen to it even if the key expression is narrower.
        # (to the table of services only: where the key expression covers health keys too, their rows
        # and rates come from the main subscription, counted once)
        if args.keyexpr != f"{keys.PREFIX}/**":
            bus.subscribe_raw(f"{keys.PREFIX}/*/{keys.HEALTH}/*", on_health)
        # Liveliness over the whole listening time, and asked once more at its end: a single query
        # right after the session opens can come back empty before the routes are in place.
        bus.watch_alive(alive_expr, on_alive, history=True)
        stop.wait(args.duration)
        last = bus.alive_now(alive_expr, timeout_s=1.0)
    with lock:
        alive = sorted(tokens | set(last))
    # the meter saw the key expression's own samples only (the extra health subscription feeds the
    # services column)
    rows = [
        {
            "key": r["key"],
            "type": r["type"],
            "rate_hz": r["rate_hz"],
            "services": ",".join(sorted(publishers.get(r["key"], ()))) or "-",
        }
        for r in meter.rows()
    ]
    if args.json:
        print(json.dumps({"keys": rows, "alive": alive}))
    else:
        print(format_table(rows) if rows else "(no samples)")
        print("\nalive:", ", ".join(alive) if alive else "(none)")
    return 0
