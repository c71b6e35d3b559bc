"""The one module that imports Zenoh: sessions, typed publishers and subscribers, liveliness.

Every sample's Zenoh encoding names its protobuf type (`application/protobuf;hilo.v1.LaserScan`), so
a monitor or recorder decodes any key without being told the type. A typed subscriber drops, counts
and logs once per kind every sample that is not what its key promises, and never lets a bad sample
or a failing handler crash the service."""

from __future__ import annotations

import json
import logging
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import zenoh
from google.protobuf.message import Message

from hilo.core import keys
from hilo.core import messages as m
from hilo.core.health import Counters

log = logging.getLogger(__name__)

DEPLOY_ZENOH = Path(__file__).resolve().parents[3] / "deploy" / "zenoh"
#: Overrides the configured connect endpoints (comma-separated) unless `--set bus.connect=` is given:
#: the launcher and the tests use it to point every child at their own router.
ENV_CONNECT = "HILO_ZENOH_CONNECT"

_time_ns = time.time_ns  # = messages.now_ns, bound here for the hot path

# str() of a sample's Encoding or KeyExpr builds a new string in Rust for every sample; the hot path looks
# the strings up by the zenoh objects' own hash and equality instead. (Cold, once per round trip, each
# Python-level step costs several times its warm-loop price; see `hilo bench bus`.)
_ENCODING_NAMES: dict[zenoh.Encoding, str] = {
    zenoh.Encoding(m.encoding_of(t)): m.encoding_of(t) for t in m.BUS_TYPES
}
_NAME_CACHE_MAX = 4096  # keys and encodings seen by one subscription; beyond this, str() each time


def _encoding_name(enc: zenoh.Encoding) -> str:
    name = _ENCODING_NAMES.get(enc)
    return name if name is not None else str(enc)


class _KeyNames:
    """The strings of the keys a wildcard subscription sees, cached by KeyExpr."""

    __slots__ = ("_names",)

    def __init__(self) -> None:
        self._names: dict[zenoh.KeyExpr, str] = {}

    def __call__(self, ke: zenoh.KeyExpr) -> str:
        name = self._names.get(ke)
        if name is None:
            name = str(ke)
            if len(self._names) < _NAME_CACHE_MAX:
                self._names[ke] = name
        return name


@dataclass
class BusConfig:
    #: Zenoh JSON5 config file; relative paths are looked up in deploy/zenoh/.
    zenoh_config: str = "peer.json5"
    #: Replace the file's connect endpoints (empty: keep the file's, or HILO_ZENOH_CONNECT).
    connect: list[str] = field(default_factory=list)
    #: Replace the file's listen endpoints (empty: keep the file's).
    listen: list[str] = field(default_factory=list)
    #: "peer", "client" or "router" (empty: the file's).
    mode: str = ""


def resolve_zenoh_config(name: str | Path) -> Path:
    """Where a Zenoh config file is read from: the path itself if absolute or present, else in
    deploy/zenoh/ (it may not exist there either)."""
    path = Path(name)
    if not path.is_absolute() and not path.exists():
        path = DEPLOY_ZENOH / path
    return path


def zenoh_config(cfg: BusConfig, use_env: bool = True) -> zenoh.Config:
    path = resolve_zenoh_config(cfg.zenoh_config)
    if not path.exists():
        raise FileNotFoundError(f"Zenoh config {cfg.zenoh_config} not found (looked in {DEPLOY_ZENOH})")
    zc = zenoh.Config.from_file(str(path))
    connect = list(cfg.connect)
    if not connect and use_env and os.environ.get(ENV_CONNECT):
        connect = [e.strip() for e in os.environ[ENV_CONNECT].split(",") if e.strip()]
    if connect:
        zc.insert_json5("connect/endpoints", json.dumps(connect))
    if cfg.listen:
        zc.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    if cfg.mode:
        zc.insert_json5("mode", json.dumps(cfg.mode))
    return zc


class RawSample(NamedTuple):
    key: str
    payload: bytes
    encoding: str


class Publisher:
    """Publishes one message type on one key: sets the header's publish stamp, sequence and frame.

    `put` is on every control loop's path: it touches each header field once and counts with the
    sequence number itself (a lock-free tally), because each Python step costs several times its
    warm-loop price when it runs once per round trip on a core woken for it."""

    def __init__(
        self,
        pub: zenoh.Publisher,
        key: str,
        msg_type: type[Message],
        frame_id: str,
        counters,
        closing: Callable[[], bool] = lambda: False,
    ):
        self._put = pub.put
        self._pub = pub
        self._closing = closing
        self.key = key
        self.msg_type = msg_type
        self.frame_id = frame_id
        self._next_seq = counters.tally_out(key).bump

    def put(self, msg: Message, source_stamp_ns: int | None = None) -> None:
        if type(msg) is not self.msg_type and not isinstance(msg, self.msg_type):
            raise TypeError(
                f"{self.key} carries {self.msg_type.DESCRIPTOR.full_name}, not {type(msg).__name__}"
            )
        h = msg.header
        h.seq = self._next_seq()
        now = _time_ns()
        if source_stamp_ns is not None:
            h.source_stamp_ns = source_stamp_ns
        elif not h.source_stamp_ns:
            h.source_stamp_ns = now  # this publisher is the origin of the measurement
        h.publish_stamp_ns = now
        if self.frame_id and not h.frame_id:  # reading h.frame_id builds a str: only when there is one to set
            h.frame_id = self.frame_id
        try:
            self._put(msg.SerializeToString())
        except zenoh.ZError:
            # a handler still running on a Zenoh thread while its bus closes publishes into a publisher
            # already undeclared: the message goes nowhere, as it would a moment later
            if not self._closing():
                raise

    def has_subscribers(self) -> bool:
        """Whether Zenoh knows of a subscriber matching this key (puts before that go nowhere)."""
        return bool(self._pub.matching_status.matching)

    def undeclare(self) -> None:
        self._pub.undeclare()


class RawPublisher:
    def __init__(self, pub: zenoh.Publisher, key: str):
        self._pub = pub
        self.key = key

    def has_subscribers(self) -> bool:
        """Whether Zenoh knows of a subscriber matching this key (puts before that go nowhere)."""
        return bool(self._pub.matching_status.matching)

    def put(self, payload: bytes, encoding: str | None = None) -> None:
        if encoding is None:
            self._pub.put(payload)
        else:
            self._pub.put(payload, encoding=zenoh.Encoding(encoding))

    def undeclare(self) -> None:
        self._pub.undeclare()


class Bus:
    """A Zenoh session for one service of one robot."""

    def __init__(self, config: BusConfig | None = None, robot: str = "", service: str = ""):
        self.config = config or BusConfig()
        self.robot = robot
        self.service = service
        self.counters = Counters(service)
        self._session = zenoh.open(zenoh_config(self.config))
        self._declared: list = []
        self._closed = False

    # -- publishing -----------------------------------------------------------------------------
    def publisher(
        self,
        key: str,
        msg_type: type[Message] | None = None,
        *,
        frame_id: str = "",
        block: bool = False,
        express: bool = True,
    ) -> Publisher:
        """A typed publisher. `block`: wait instead of dropping when the network is congested (for
        replays and data that must not be lost); `express`: send at once, without batching (the
        control loop's messages are small and latency matters)."""
        msg_type = msg_type or keys.type_for_key(key)
        if msg_type is None:
            raise ValueError(f"{key!r} is not a hilo key with a known type; pass msg_type")
        pub = self._session.declare_publisher(
            key,
            encoding=zenoh.Encoding(m.encoding_of(msg_type)),
            congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
            express=express,
        )
        self._declared.append(pub)
        return Publisher(pub, key, msg_type, frame_id, self.counters, closing=lambda: self._closed)

    def raw_publisher(self, key: str, *, block: bool = True, express: bool = False) -> RawPublisher:
        pub = self._session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
            express=express,
        )
        self._declared.append(pub)
        return RawPublisher(pub, key)

    # -- subscribing ----------------------------------------------------------------------------
    def subscribe(
        self,
        keyexpr: str,
        callback: Callable[[Message, str], None],
        msg_type: type[Message] | None = None,
        *,
        check_backwards: bool = True,
    ):
        """Typed subscription: the callback gets (message, key) for valid samples only.

        The expected type is msg_type, else the type of the key expression's topic; samples of
        another type, undecodable ones, ones without header, non-finite or out-of-range ones, with
        a source stamp from the future or going backwards on their key, are dropped and counted."""
        expected = msg_type or keys.type_for_key(keyexpr)
        counters = self.counters
        decode, parse, validate, Invalid = m.decode, m.parse, m.validate, m.InvalidMessage
        # Comparing the sample's Encoding with the expected one is a single call into zenoh; looking its
        # name up costs several (hashing in Rust), so that is left to the samples that do not match.
        expected_encoding = zenoh.Encoding(m.encoding_of(expected)) if expected is not None else None
        last_stamp: dict[str, int] = {}  # per key: the backwards mark (the last stamp, at most now)
        last_raw: dict[str, int] = {}  # ... and the last stamp itself
        # An exact key needs neither its name from each sample nor a lock to count it.
        exact = keyexpr if not any(c in keyexpr for c in "*$") else None
        tally = counters.tally_in(exact).bump if exact else None
        key_name = _KeyNames()

        def on_sample(sample: zenoh.Sample) -> None:
            if exact:
                k = exact
                tally()
            else:
                k = key_name(sample.key_expr)
                counters.count_in(k)
            try:
                payload = sample.payload.to_bytes()
                encoding = sample.encoding
                if encoding == expected_encoding:
                    msg = parse(expected, payload)
                else:
                    msg = decode(payload, _encoding_name(encoding), expected)
                now = _time_ns()
                stamp = validate(msg, now=now, payload=payload)
                if check_backwards:
                    # a stamp ahead of this clock (within the tolerance) sets the mark at now, not at
                    # itself: one sample stamped 0.45 s ahead had every true one after it dropped as
                    # going backwards for 0.45 s (the planner's pose frozen). A sample ahead of now is
                    # still judged against the last one's own stamp: a sender whose clock leads must
                    # not go backwards unseen.
                    mark = last_stamp.get(k, 0)
                    if mark > now:
                        # a mark is never set past this clock: the clock stepped back since (NTP after
                        # boot). Kept, it dropped every sample for as long as the step (a walker
                        # without odometry, halted 2 s for a 2 s step): forgotten, the key starts anew
                        log.warning("%s: the clock stepped back %.3f s; its backwards check starts anew",
                                    k, (mark - now) / 1e9)  # fmt: skip
                        mark = 0
                        last_raw.pop(k, None)
                    if stamp > now:
                        mark = max(mark, last_raw.get(k, 0))
                    if stamp < mark:
                        raise Invalid("stamp_backwards", f"{(mark - stamp) / 1e6:.1f} ms back")
                    last_stamp[k] = stamp if stamp <= now else now
                    last_raw[k] = stamp
            except Invalid as e:
                counters.drop(e.kind, e.detail, k)
                return
            try:
                callback(msg, k)
            except Exception as e:  # a failing handler must not kill Zenoh's thread or the service
                if counters.drop("handler_error", repr(e), k):  # its traceback once, as for every kind
                    log.exception("handler for %s failed", k)

        sub = self._session.declare_subscriber(keyexpr, on_sample)
        self._declared.append(sub)
        return sub

    def subscribe_raw(self, keyexpr: str, callback: Callable[[RawSample], None]):
        """Every sample as (key, payload bytes, encoding string), undecoded: recorders and monitors."""

        key_name = _KeyNames()

        def on_sample(sample: zenoh.Sample) -> None:
            callback(
                RawSample(
                    key_name(sample.key_expr), sample.payload.to_bytes(), _encoding_name(sample.encoding)
                )
            )

        sub = self._session.declare_subscriber(keyexpr, on_sample)
        self._declared.append(sub)
        return sub

    # -- liveliness -----------------------------------------------------------------------------
    def declare_alive(self, service: str | None = None, robot: str | None = None):
        token = self._session.liveliness().declare_token(
            keys.alive(robot or self.robot, service or self.service)
        )
        self._declared.append(token)
        return token

    def watch_alive(self, keyexpr: str, callback: Callable[[str, bool], None], history: bool = True):
        """callback(key, alive) when a liveliness token appears or goes (a dead process's within ms)."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self._session.liveliness().declare_subscriber(keyexpr, on_sample, history=history)
        self._declared.append(sub)
        return sub

    def alive_now(self, keyexpr: str, timeout_s: float = 1.0) -> list[str]:
        replies = self._session.liveliness().get(keyexpr, timeout=timeout_s)
        return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)

    # -- lifetime -------------------------------------------------------------------------------
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # already gone with its session
                pass
        self._session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def keyexpr_intersects(a: str, b: str) -> bool:
    """Whether two key expressions share a key (Zenoh's rules for `*`, `**`, `$*`); ValueError for
    an invalid one (such as `a/b*`: within a chunk, Zenoh writes `a/b$*`)."""
    try:
        return zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b))
    except zenoh.ZError as e:
        raise ValueError(f"invalid key expression {a!r} or {b!r}: {e}") from None


_ADDRESS_IN_USE = re.compile(r"Address already in use|os error 98\b|EADDRINUSE")


class BadBusConfig(ValueError):
    """A Zenoh configuration that Zenoh cannot read (an endpoint written wrong): the user's to fix."""


class BusOpenError(RuntimeError):
    """A session that a readable configuration could not open (a port in use): it may clear."""


def open_router(listen: list[str] | None = None, zenoh_config_file: str = "router.json5") -> zenoh.Session:
    """A Zenoh router session in this process (`hilo router`). Raises FileNotFoundError or BadBusConfig
    for a configuration that is wrong, BusOpenError for one that cannot be opened now."""
    cfg = BusConfig(zenoh_config=zenoh_config_file, listen=list(listen or []), mode="router")
    try:
        zc = zenoh_config(cfg, use_env=False)
    except zenoh.ZError as e:
        raise BadBusConfig(str(e)) from None
    try:
        return zenoh.open(zc)
    except zenoh.ZError as e:
        # Zenoh 1.10 reports most bad settings only here (a port out of range, an unknown protocol, a host
        # that does not resolve or is not this machine's, a TLS key file missing), and has no error
        # kinds: a port in use is told by its OS error, the one failure that may clear by itself
        if _ADDRESS_IN_USE.search(str(e)):
            raise BusOpenError(str(e)) from None
        raise BadBusConfig(str(e)) from None


def init_logging(level: str = "error") -> None:
    """Zenoh's own (Rust) logging, from RUST_LOG or the given level."""
    zenoh.init_log_from_env_or(level)
