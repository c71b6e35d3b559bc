"""`hilo play FILE.mcap [--rate R] [--loop] [--keys KEYEXPR] [--start S] [--remap FROM=TO] [--keep-stamps] [--allow-commands]`

Republishes a recording with its original timing (log times) scaled by R, on the monotonic clock
(sleep until shortly before each message, then busy-wait the rest); `--rate 0` publishes as fast as
the bus takes it (blocking congestion control: nothing dropped by the player).

Stamps (DESIGN.md, "Replay"): by default every hilo header is restamped, its source and publish
stamps t mapped to now_0 + (t - t_0) / R, where t_0 is the log time of the first message played
and now_0 the wall clock when it is published; a new now_0 at start, after --start and at every
--loop pass. Source stamps earlier than their log time keep their (scaled) offset; a stamp that would
lead the clock is held at the clock, and one that would go backwards on its key is held at the last,
so freshness checks and latencies read true downstream. At `--rate 0` there is no timeline: a stamp
keeps its offset to its message's log time, from the moment it is published. Messages are decoded
with their schema, restamped and re-encoded with the schema's encoding; those without a schema or a
header are republished unchanged. `--keep-stamps` republishes payloads byte for byte (meant for
rate 1 without --loop).

Actuator commands (`hilo/<robot>/cmd`, `hilo/<robot>/torque`, keys.ACTUATOR_COMMANDS: what `drive`
acts on), judged by the key they would go out on after --remap, are skipped, since restamped as fresh
they would move a live robot; the count skipped is said once on stderr. `--allow-commands` plays
them too. So are model weights (`hilo/<robot>/weights/*`): a live planner, intention or assist
service would install a recording's old policy and restart on it; `--allow-weights` plays them. A
--remap target must be a key (no wildcards, which would reach commands past that check), and every
recorded topic must be one after --remap (a ROS-style `/robot/odom` needs `--remap /robot=robot`):
else exit 2 before anything is published."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from google.protobuf.message import Message
from tqdm import tqdm

from hilo.core import keys as keylib
from hilo.core import messages as m
from hilo.core.bus import Bus, BusConfig, RawPublisher, keyexpr_intersects
from hilo.core.cli_args import key_expression
from hilo.core.signals import on_stop_signals
from hilo.tools.mcap_io import (
    Entry,
    NotMcapError,
    ReadResult,
    check_mcap,
    iter_entries,
    not_mcap,
    read_summary,
)

log = logging.getLogger(__name__)

#: Busy-wait the last this many seconds before a message: sleep wakes up late by ~0.1-1 ms here.
SPIN_S = 0.002


def parse_remap(items: list[str]) -> list[tuple[str, str]]:
    out = []
    for item in items:
        if "=" not in item:
            raise ValueError(f"--remap {item!r}: expected FROM=TO")
        a, b = item.split("=", 1)
        a, b = a.strip().rstrip("/"), b.strip().rstrip("/")
        if not a or not b:
            raise ValueError(f"--remap {item!r}: empty prefix")
        if "*" in a or "$" in a:  # matched as a literal prefix, it matched nothing and played unremapped
            raise ValueError(f"--remap {item!r}: FROM is a key prefix, not a key expression (no '*' or '$')")
        if not is_key(b):
            raise ValueError(
                f"--remap {item!r}: {b!r} is not a key prefix (no '*', '$', empty chunk or leading '/')"
            )
        out.append((a, b))
    return out


def is_key(k: str) -> bool:
    """Whether k is one concrete Zenoh key: no wildcard (`*`, `$*`), no empty chunk, no leading '/'."""
    if not k or "*" in k or "$" in k:
        return False
    try:
        keyexpr_intersects(k, k)
    except ValueError:
        return False
    return True


def under_prefix(key: str, prefix: str) -> bool:
    """Whether key is prefix or lies under it, in whole chunks (hilo/walker1 is no prefix of hilo/walker10)."""
    return key == prefix or key.startswith(prefix + "/")


def remap_key(key: str, remaps: list[tuple[str, str]]) -> str:
    """Replace a key's prefix (whole chunks only: hilo/walker1 does not match hilo/walker10)."""
    for a, b in remaps:
        if under_prefix(key, a):
            return b + key[len(a) :]
    return key


def sleep_until(target: float, stop: threading.Event, spin_s: float = SPIN_S) -> bool:
    """Wait until monotonic time `target`; False if stopped first."""
    while True:
        left = target - time.monotonic()
        if left <= 0:
            return True
        if left > spin_s:
            if stop.wait(left - spin_s):
                return False
        elif stop.is_set():
            return False
        # else: spin, for sub-millisecond precision


@dataclass
class PlayStats:
    played: int = 0
    restamped: int = 0
    unchanged: int = 0
    undecodable: int = 0
    passes: int = 0
    max_late_ms: float = 0.0
    late_count: int = 0  # published more than 1 ms after its time
    keys: set[str] = field(default_factory=set)
    #: Actuator commands left out (no --allow-commands), and the keys they would have gone out on.
    skipped_commands: int = 0
    skipped_command_keys: set[str] = field(default_factory=set)
    #: Model weights left out (no --allow-weights), and their keys.
    skipped_weights: int = 0
    skipped_weights_keys: set[str] = field(default_factory=set)
    elapsed_s: float = 0.0


class Player:
    def __init__(
        self,
        bus: Bus,
        path: str | Path,
        *,
        rate: float = 1.0,
        keys: list[str] | None = None,
        start_s: float = 0.0,
        remaps: list[tuple[str, str]] | None = None,
        keep_stamps: bool = False,
        loop: bool = False,
        spin_s: float = SPIN_S,
        allow_commands: bool = False,
        allow_weights: bool = False,
    ):
        if rate < 0:
            raise ValueError("rate must be >= 0")
        self.bus = bus
        self.path = Path(path)
        self.rate = rate
        self.keys = list(keys or [])
        self.start_ns = int(start_s * 1e9)
        self.remaps = list(remaps or [])
        self.keep_stamps = keep_stamps
        self.loop = loop
        self.spin_s = spin_s
        self.allow_commands = allow_commands
        self.allow_weights = allow_weights
        self.stats = PlayStats()
        self._pubs: dict[str, RawPublisher] = {}
        self._decoders: dict[int, tuple[Callable[[bytes], Message] | None, str]] = {}
        self._keep: dict[int, bool] = {}
        self._skip_command: dict[int, bool] = {}
        self._out_key: dict[int, str] = {}
        self._last: dict[tuple[str, int], int] = {}
        self._warned_tail = False
        self._topics: set[str] | None = None  # recorded_topics, once read
        # Per pass: the timeline origin.
        self._t0 = 0
        self._wall0 = 0

    # -- what a channel becomes ---------------------------------------------------------------
    def _matches(self, key: str) -> bool:
        """Whether a recorded topic is selected by --keys (a topic that is no key, such as a ROS-style
        `/robot/odom`, matches none)."""
        if not self.keys:
            return True
        try:
            return any(keyexpr_intersects(k, key) for k in self.keys)
        except ValueError:
            return False

    def _withheld(self, out_key: str) -> str:
        """What this replay leaves out on out_key: "command" (no allow_commands), "weights" (no
        allow_weights), or ""."""
        if not self.allow_commands and keylib.is_actuator_command(out_key):
            return "command"
        if not self.allow_weights and keylib.is_weights(out_key):
            return "weights"
        return ""

    def recorded_topics(self) -> set[str]:
        """The file's topics, read once (from its summary, or by reading through a file cut short)."""
        if self._topics is None:
            s = read_summary(self.path)
            if s is not None:
                self._topics = {c.topic for c in s.channels.values()}
            else:
                self._topics = {e.key for e in iter_entries(self.path)}
        return set(self._topics)

    def bad_topics(self, selected_only: bool = True) -> list[str]:
        """Recorded topics that are no key after --remap (played, they would fail on the first put);
        `selected_only`: those --keys selects (a topic that is no key matches no key expression)."""
        return sorted(
            t
            for t in self.recorded_topics()
            if (self._matches(t) or not selected_only) and not is_key(remap_key(t, self.remaps))
        )

    def publisher(self, key: str) -> RawPublisher:
        pub = self._pubs.get(key)
        if pub is None:
            # Blocking: a replay must not lose data; express at rate > 0: timing matters more than batching.
            pub = self._pubs[key] = self.bus.raw_publisher(key, block=True, express=self.rate > 0)
        return pub

    def _decoder(self, e: Entry) -> tuple[Callable[[bytes], Message] | None, str]:
        cid = e.channel.id
        d = self._decoders.get(cid)
        if d is None:
            fn = None
            enc = e.encoding
            s = e.schema
            if s is not None and s.encoding == "protobuf":
                cls = m.TYPES_BY_NAME.get(s.name)
                if cls is not None:
                    fn = cls.FromString
                else:  # a type this build does not know: its schema in the file describes it
                    from mcap_protobuf.decoder import DecoderFactory

                    fn = DecoderFactory().decoder_for(e.channel.message_encoding, s)
                enc = m.ENCODING_PREFIX + s.name
            d = self._decoders[cid] = (fn, enc)
        return d

    def planned_keys(self) -> list[str]:
        """The output keys this replay will publish on, from the summary (or a read through)."""
        topics = self.recorded_topics()
        out = {remap_key(t, self.remaps) for t in topics if is_key(t) and self._matches(t)}
        return sorted(k for k in out if not self._withheld(k))

    def planned_count(self) -> int | None:
        s = read_summary(self.path)
        if s is None or s.statistics is None or self.start_ns:
            return None
        counts = s.statistics.channel_message_counts
        return sum(
            n
            for cid, n in counts.items()
            if cid in s.channels
            and self._matches(s.channels[cid].topic)
            and not self._withheld(remap_key(s.channels[cid].topic, self.remaps))
        )

    def wait_for_subscribers(self, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """Declare the publishers up front and wait until one has a subscriber (or timeout)."""
        pubs = [self.publisher(k) for k in self.planned_keys()]
        stop = stop or threading.Event()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not stop.is_set():
            if any(p.has_subscribers() for p in pubs):
                return True
            stop.wait(0.01)
        return any(p.has_subscribers() for p in pubs)

    # -- stamps ---------------------------------------------------------------------------------
    def _map(self, out_key: str, slot: int, stamp: int, log_time: int, clock_ns: int) -> int:
        """clock_ns: the wall time the message goes out at (its slot on the timeline, or now)."""
        if stamp <= 0:
            return stamp  # unset stays unset
        if self.rate > 0:
            new = self._wall0 + int((stamp - self._t0) / self.rate)
        else:
            new = clock_ns + (stamp - log_time)
        new = min(new, clock_ns)  # never lead the clock
        k = (out_key, slot)
        last = self._last.get(k, 0)
        if new < last:  # never backwards on a key
            new = last
        self._last[k] = new
        return new

    def _restamp(self, e: Entry, out_key: str, clock_ns: int) -> tuple[bytes, str]:
        fn, enc = self._decoder(e)
        if fn is None:
            self.stats.unchanged += 1
            return e.payload, e.encoding
        try:
            msg = fn(e.payload)
        except Exception:  # a damaged payload goes out as recorded: the subscribers judge it
            self.stats.undecodable += 1
            return e.payload, e.encoding
        if "header" not in msg.DESCRIPTOR.fields_by_name or not msg.HasField("header"):
            self.stats.unchanged += 1
            return e.payload, e.encoding
        h = msg.header
        h.source_stamp_ns = self._map(out_key, 0, h.source_stamp_ns, e.log_time_ns, clock_ns)
        h.publish_stamp_ns = self._map(out_key, 1, h.publish_stamp_ns, e.log_time_ns, clock_ns)
        self.stats.restamped += 1
        return msg.SerializeToString(), enc

    # -- the timeline ---------------------------------------------------------------------------
    def play_pass(self, stop: threading.Event, progress: tqdm | None = None) -> bool:
        """One pass through the file; False if stopped."""
        st = self.stats
        file_t0: int | None = None
        started = False
        mono0 = 0.0
        t_prev = 0
        result = ReadResult()
        for e in iter_entries(self.path, result=result):
            if stop.is_set():
                return False
            if file_t0 is None:
                file_t0 = e.log_time_ns
            if e.log_time_ns < file_t0 + self.start_ns:
                continue
            cid = e.channel.id
            keep = self._keep.get(cid)
            if keep is None:
                keep = self._keep[cid] = self._matches(e.key)
                self._out_key[cid] = remap_key(e.key, self.remaps)
                self._skip_command[cid] = self._withheld(self._out_key[cid])
            if not keep:
                continue
            out_key = self._out_key[cid]
            withheld = self._skip_command[cid]
            if withheld == "command":
                st.skipped_commands += 1
                st.skipped_command_keys.add(out_key)
                continue
            if withheld == "weights":
                st.skipped_weights += 1
                st.skipped_weights_keys.add(out_key)
                continue
            # First-use costs (declaring a publisher, building a decoder) before the clock runs.
            pub = self.publisher(out_key)
            if not self.keep_stamps:
                self._decoder(e)
            t = max(e.log_time_ns, t_prev)  # a log time going back plays at once
            t_prev = t
            if not started:
                started = True
                self._t0 = t
                # Wall first: a delay between the two reads then makes stamps lag, never lead.
                self._wall0 = m.now_ns()
                mono0 = time.monotonic()
            if self.rate > 0:
                # Everything but the put happens before the wait: the message leaves on time.
                offset_ns = int((t - self._t0) / self.rate)
                target = mono0 + offset_ns / 1e9
                if self.keep_stamps:
                    payload, enc = e.payload, e.encoding
                else:
                    payload, enc = self._restamp(e, out_key, self._wall0 + offset_ns)
                if not sleep_until(target, stop, self.spin_s):
                    return False
            elif self.keep_stamps:
                payload, enc = e.payload, e.encoding
            else:
                payload, enc = self._restamp(e, out_key, m.now_ns())
            pub.put(payload, enc)
            if self.rate > 0:
                late_ms = (time.monotonic() - target) * 1e3
                if late_ms > 1.0:
                    st.late_count += 1
                st.max_late_ms = max(st.max_late_ms, late_ms)
            st.played += 1
            st.keys.add(out_key)
            if progress is not None:
                progress.update(1)
        if not result.started:  # not a recording cut short: no recording at all
            raise not_mcap(self.path, result)
        if result.error and not self._warned_tail:
            self._warned_tail = True
            log.warning("%s is cut short (%s): played up to its last whole chunk", self.path, result.error)
        st.passes += 1
        return True

    def run(self, stop: threading.Event, show_progress: bool = True) -> PlayStats:
        t_start = time.monotonic()
        total = self.planned_count()
        with tqdm(
            total=total, unit="msg", file=sys.stderr, disable=not show_progress, mininterval=0.5, leave=False
        ) as bar:
            while not stop.is_set():
                if not self.play_pass(stop, bar):
                    break
                if not self.loop:
                    break
                if self.stats.played == 0:
                    log.warning("nothing to play in %s with these filters", self.path)
                    break
                bar.reset(total=total)
        self.stats.elapsed_s = time.monotonic() - t_start
        return self.stats


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hilo play", description=__doc__.split("\n\n")[1])
    p.add_argument("file", help="MCAP recording (a file cut short plays up to its last whole chunk)")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor; 0: as fast as the bus takes it")
    p.add_argument("--loop", action="store_true", help="play again and again until SIGINT/SIGTERM")
    p.add_argument(
        "--keys",
        action="append",
        default=[],
        type=key_expression,
        metavar="KEYEXPR",
        help="play only the recorded keys matching this (before --remap)",
    )
    p.add_argument("--start", type=float, default=0.0, metavar="SECONDS", help="skip the first S seconds")
    p.add_argument("--remap", action="append", default=[], metavar="FROM=TO", help="replace a key prefix")
    p.add_argument("--keep-stamps", action="store_true", help="republish payloads byte for byte")
    p.add_argument(
        "--allow-commands",
        action="store_true",
        help="also play actuator commands (hilo/<robot>/cmd, torque), which are skipped by default: "
        "restamped as fresh, drive would act on them",
    )
    p.add_argument(
        "--allow-weights",
        action="store_true",
        help="also play model weights (hilo/<robot>/weights/*), skipped by default: a live service would "
        "install the recording's old model",
    )
    p.add_argument(
        "--wait-subscribers",
        type=float,
        default=1.0,
        metavar="S",
        help="wait up to S seconds for a subscriber before starting (0: do not wait)",
    )
    p.add_argument(
        "--linger",
        type=float,
        default=1.0,
        metavar="S",
        help="after the last sample, keep the session open S seconds for slow subscribers to take what "
        "is queued for them (a stop signal ends it)",
    )
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint (default: config)")
    p.add_argument("--zenoh-config", default=BusConfig.zenoh_config, help="Zenoh JSON5 config")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        remaps = parse_remap(args.remap)
    except ValueError as e:
        p.error(str(e))
    if args.rate < 0:
        p.error("--rate must be >= 0")
    # Before the bus: a file that is no recording at all is an error (exit 2), not "0 messages played";
    # one cut short plays up to its last whole chunk.
    path = Path(args.file)
    if not path.is_file():
        what = "is a directory" if path.is_dir() else "is not a file" if path.exists() else "does not exist"
        print(f"hilo play: {args.file} {what}", file=sys.stderr)
        return 2
    try:
        check_mcap(path)
    except NotMcapError as e:
        print(f"hilo play: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"hilo play: cannot read {args.file}: {e.strerror or e}", file=sys.stderr)
        return 2
    if args.keep_stamps and (args.loop or args.rate != 1.0):
        log.warning("--keep-stamps with --loop or rate != 1: stamps will not follow the clock")
    stop = threading.Event()

    def on_signal(name: str) -> None:
        log.info("%s: stopping", name)
        stop.set()

    on_stop_signals(on_signal)
    with Bus(BusConfig(zenoh_config=args.zenoh_config, connect=list(args.connect)), service="play") as bus:
        player = Player(
            bus,
            args.file,
            rate=args.rate,
            keys=args.keys,
            start_s=args.start,
            remaps=remaps,
            keep_stamps=args.keep_stamps,
            loop=args.loop,
            allow_commands=args.allow_commands,
            allow_weights=args.allow_weights,
        )
        topics = player.recorded_topics()
        for a, b in remaps:  # a typo in FROM would replay on the recorded (perhaps live) keys unseen
            if not any(under_prefix(t, a) for t in topics):
                print(f"hilo play: --remap {a}={b}: no recorded topic starts with {a!r}", file=sys.stderr)
        bad = player.bad_topics()
        if not bad and args.keys and not player.planned_keys():  # nothing selected: say why if it is this
            bad = player.bad_topics(selected_only=False)
        if bad:
            print(
                f"hilo play: recorded topic(s) {', '.join(map(repr, bad[:5]))} are no Zenoh key after --remap "
                "(a leading '/', an empty chunk or a wildcard): remap them, e.g. --remap /robot=robot",
                file=sys.stderr,
            )
            return 2
        if args.wait_subscribers > 0 and not player.wait_for_subscribers(args.wait_subscribers, stop):
            log.info("no subscriber after %.1f s; playing anyway", args.wait_subscribers)
        print(f"playing {args.file} at rate {args.rate:g}", file=sys.stderr, flush=True)
        st = player.run(stop, show_progress=not args.no_progress)
        # let the last samples leave before the session closes: what is still queued for a slow
        # subscriber is lost with it (at --rate 0 behind one taking 0.5 ms a sample, the last 2,908 of
        # 20,000 with a 0.1 s pause; none with 8 s)
        stop.wait(args.linger)
    if st.skipped_commands:
        print(
            f"hilo play: skipped {st.skipped_commands} actuator commands on "
            f"{', '.join(sorted(st.skipped_command_keys))} (--allow-commands plays them)",
            file=sys.stderr,
        )
    if st.skipped_weights:
        print(
            f"hilo play: skipped {st.skipped_weights} model weights on "
            f"{', '.join(sorted(st.skipped_weights_keys))} (--allow-weights plays them)",
            file=sys.stderr,
        )
    print(
        f"played {st.played} messages on {len(st.keys)} keys in {st.elapsed_s:.2f} s, {st.passes} "
        f"pass(es); restamped {st.restamped}, unchanged {st.unchanged}, undecodable {st.undecodable}; "
        f"late >1 ms: {st.late_count}, max late {st.max_late_ms:.2f} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
