"""`hilo record` and `hilo play` as real processes on loopback, and the MCAP reading/writing API."""

from __future__ import annotations

import json
import os
import signal
import statistics
import time
from pathlib import Path

import pytest
from mcap.records import Schema
from support import spawn, stop, wait_for

from hilo.core import messages as m
from hilo.core.bus import Bus
from hilo.tools import mcap_io
from hilo.tools.mcap_io import McapWriter, iter_messages, read_summary

pytestmark = pytest.mark.integration

UNKNOWN_PROTO = "application/protobuf;hilo.v1.NotAType"


def _start_recorder(tmp_path: Path, out: Path, keyexpr: str, *extra: str):
    with open(tmp_path / f"{out.stem}.err", "w") as err:  # the child keeps its own descriptor
        proc = spawn(["record", "-o", str(out), keyexpr, "--json", *extra], stderr=err)
    ok = wait_for(lambda: "recording " in (tmp_path / f"{out.stem}.err").read_text(), timeout=15)
    assert ok, (tmp_path / f"{out.stem}.err").read_text()
    return proc


def _wait_matched(*pubs) -> None:
    assert wait_for(lambda: all(p.has_subscribers() for p in pubs), timeout=10)
    time.sleep(0.1)


class _Sink:
    """A subscriber in this process: (monotonic s, wall ns, key, payload, encoding) per sample."""

    def __init__(self, bus: Bus, keyexpr: str):
        self.got: list[tuple[float, int, str, bytes, str]] = []
        bus.subscribe_raw(keyexpr, self._on)

    def _on(self, s) -> None:
        self.got.append((time.monotonic(), time.time_ns(), s.key, s.payload, s.encoding))

    def headers(self, key: str | None = None) -> list[tuple[int, m.Header]]:
        """(arrival wall ns, header) of the known-type samples, optionally of one key."""
        out = []
        for _, wall, k, payload, enc in self.got:
            if key is not None and k != key:
                continue
            out.append((wall, m.decode(payload, enc).header))
        return out


def _timing_bounds() -> tuple[float, float]:
    """(p50, max) bounds in ms for timing errors: within 5 ms on a machine with cores to spare. On
    oversubscribed shared cores a descheduled process is late by several ms whatever the player
    does, and then only gross errors fail."""
    load_per_core = os.getloadavg()[0] / (os.cpu_count() or 1)
    # 2 ms at p50 even so: the 1-minute load average lags a burst of other work (a median of 1.44 ms
    # was seen against a 1 ms bound); a player that ignored the timeline errs by a whole 10-20 ms gap
    p50_ms, bound_ms = (2.0, 10.0) if load_per_core < 0.75 else (5.0, 30.0)
    print(f"load per core {load_per_core:.2f}: timing bounds p50 {p50_ms} ms, max {bound_ms} ms")
    return p50_ms, bound_ms


def _play(args: list[str], timeout: float = 30) -> str:
    proc = spawn(["play", *args, "--wait-subscribers", "5", "--no-progress"])
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    print(out.strip())
    return out


# -- record, SIGTERM, play --keep-stamps ----------------------------------------------------------


def test_record_sigterm_then_play_keep_stamps(router, tmp_path):
    out = tmp_path / "rec.mcap"
    rec = _start_recorder(tmp_path, out, "hilo/rp1/**")
    sent: list[tuple[str, bytes, str]] = []
    with Bus(service="test") as bus:
        human = bus.publisher("hilo/rp1/human", block=True)
        cmd = bus.publisher("hilo/rp1/cmd", block=True)
        note = bus.raw_publisher("hilo/rp1/note", express=True)
        odd = bus.raw_publisher("hilo/rp1/mystery", express=True)
        _wait_matched(human, cmd, note, odd)
        for i in range(60):
            if i % 10 == 3:
                payload, enc = f"note {i}".encode(), "text/plain"
                note.put(payload, enc)
                sent.append(("hilo/rp1/note", payload, enc))
            elif i % 10 == 7:
                payload, enc = b"\x08\x01\x12\x03abc", UNKNOWN_PROTO
                odd.put(payload, enc)
                sent.append(("hilo/rp1/mystery", payload, enc))
            elif i % 2:
                msg = m.HumanState(confidence=0.5)
                msg.com.x = i
                human.put(msg)
                sent.append(("hilo/rp1/human", msg.SerializeToString(), m.encoding_of(m.HumanState)))
            else:
                msg = m.VelocityCommand(v=0.01 * i)
                cmd.put(msg)
                sent.append(("hilo/rp1/cmd", msg.SerializeToString(), m.encoding_of(m.VelocityCommand)))
            time.sleep(0.005 + 0.035 * ((i * 7) % 11) / 10)  # irregular gaps, 5..40 ms
        time.sleep(0.3)
    assert stop(rec, timeout=10) == 0
    counts = json.loads([ln for ln in rec.stdout.read().splitlines() if ln.startswith("{")][-1])
    assert counts["written"] == counts["received"] == len(sent) and counts["dropped"] == 0

    # SIGTERM closed the file: summary, statistics, chunk indexes.
    summary = read_summary(out)
    assert summary is not None and summary.statistics.message_count == len(sent)
    assert summary.chunk_indexes
    chans = {c.topic: c for c in summary.channels.values()}
    human_schema: Schema = summary.schemas[chans["hilo/rp1/human"].schema_id]
    assert human_schema.name == "hilo.v1.HumanState" and human_schema.encoding == "protobuf"
    assert chans["hilo/rp1/human"].message_encoding == "protobuf"
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    files = {f.name for f in FileDescriptorSet.FromString(human_schema.data).file}
    assert "hilo_proto/v1/header.proto" in files  # dependencies included, as Foxglove needs
    # Unknown encodings are kept, schemaless, the encoding in the channel metadata.
    for key, enc in (("hilo/rp1/note", "text/plain"), ("hilo/rp1/mystery", UNKNOWN_PROTO)):
        assert chans[key].schema_id == 0 and chans[key].metadata["zenoh_encoding"] == enc

    # Decodable from the file alone, as Foxglove does it: each schema's FileDescriptorSet in a fresh pool.
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(out, "rb") as f:
        decoded = list(
            make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["hilo/rp1/human", "hilo/rp1/cmd"]
            )
        )
    assert len(decoded) == sum(1 for k, _, _ in sent if k in ("hilo/rp1/human", "hilo/rp1/cmd"))
    assert all(d.decoded_message.header.publish_stamp_ns > 0 for d in decoded)

    recorded = list(iter_messages(out))
    assert [(r.key, r.payload, r.encoding) for r in recorded] == sent
    # publish_time is the header's publish stamp where there is a header, else the log time.
    for r in recorded:
        h = mcap_io.header_of(r.payload) if r.encoding.startswith(m.ENCODING_PREFIX + "hilo.v1.") else None
        if r.encoding in (m.encoding_of(m.HumanState), m.encoding_of(m.VelocityCommand)):
            assert h is not None and r.publish_time_ns == h.publish_stamp_ns <= r.log_time_ns
        elif r.encoding == "text/plain":
            assert r.publish_time_ns == r.log_time_ns

    # Replay byte for byte at rate 1: same payloads, same order, same timing.
    with Bus(service="sink") as bus:
        sink = _Sink(bus, "hilo/rp1/**")
        _play([str(out), "--keep-stamps", "--allow-commands"])  # the cmd samples too: all of it
        assert wait_for(lambda: len(sink.got) >= len(sent), timeout=5)
    assert [(k, p, e) for _, _, k, p, e in sink.got] == sent
    arr = [t for t, *_ in sink.got]
    logt = [r.log_time_ns / 1e9 for r in recorded]
    gap_err = sorted(abs((arr[i] - arr[i - 1]) - (logt[i] - logt[i - 1])) * 1e3 for i in range(1, len(arr)))
    # Drift: each arrival against the recorded timeline, up to the replay's constant latency.
    lat = statistics.median(a - lt for a, lt in zip(arr, logt, strict=True))
    drift = sorted(abs(a - lt - lat) * 1e3 for a, lt in zip(arr, logt, strict=True))
    p90 = gap_err[int(0.9 * (len(gap_err) - 1))]
    print(
        f"\nkeep-stamps timing at rate 1: inter-arrival error p50 {statistics.median(gap_err):.3f} ms, "
        f"p90 {p90:.3f} ms, max {gap_err[-1]:.3f} ms; drift from the recorded timeline "
        f"p50 {statistics.median(drift):.3f} ms, max {drift[-1]:.3f} ms"
    )
    p50_ms, bound_ms = _timing_bounds()
    assert statistics.median(gap_err) < p50_ms and gap_err[-1] < bound_ms
    assert statistics.median(drift) < p50_ms and drift[-1] < bound_ms


# -- play on a recording written offline -------------------------------------------------------

DT_NS = 20_000_000  # 50 Hz
N_PER_KEY = 50  # 1 s
SRC_OFFSET_NS = -5_000_000  # the measurement 5 ms before the recorder got it
PUB_OFFSET_NS = -1_000_000


@pytest.fixture(scope="module")
def offline_file(tmp_path_factory) -> tuple[Path, int]:
    """A 1 s recording made an hour ago, written without a bus (as the demo derives its recordings)."""
    path = tmp_path_factory.mktemp("play") / "offline.mcap"
    t0 = m.now_ns() - 3600 * 10**9
    with McapWriter(path) as w:
        for i in range(N_PER_KEY):
            t = t0 + i * DT_NS
            for j, key in enumerate(("hilo/w1/human", "hilo/w10/human", "hilo/w1/cmd")):
                lt = t + j * 1_000_000
                if key.endswith("cmd"):
                    msg = m.VelocityCommand(v=0.1 * i)
                else:
                    msg = m.HumanState(confidence=0.9)
                    msg.com.x = i
                msg.header.seq = i
                msg.header.source_stamp_ns = lt + SRC_OFFSET_NS
                msg.header.publish_stamp_ns = lt + PUB_OFFSET_NS
                w.write_message(key, msg, log_time_ns=lt)
            if i == 10:
                w.write("hilo/w1/note", b"plain text", "text/plain", t + 5_000_000)
    return path, t0


def _check_restamped(sink: _Sink, key: str) -> list[m.Header]:
    hs = sink.headers(key)
    assert hs
    for wall, h in hs:
        assert h.source_stamp_ns <= h.publish_stamp_ns <= wall, (key, h, wall)  # never ahead of the clock
        assert wall - h.publish_stamp_ns < 500_000_000, (key, h, wall)  # and fresh, not an hour old
    src = [h.source_stamp_ns for _, h in hs]
    pub = [h.publish_stamp_ns for _, h in hs]
    assert all(b >= a for a, b in zip(src, src[1:], strict=False))  # never backwards
    assert all(b >= a for a, b in zip(pub, pub[1:], strict=False))
    return [h for _, h in hs]


def test_play_restamps_on_the_scaled_timeline(router, offline_file):
    path, _ = offline_file
    with Bus(service="sink") as bus:
        sink = _Sink(bus, "hilo/**")
        t_start = time.monotonic()
        out = _play([str(path), "--rate", "2", "--allow-commands"])  # hilo/w1/cmd restamped too
        took = time.monotonic() - t_start
        assert wait_for(lambda: len(sink.got) >= 3 * N_PER_KEY + 1, timeout=5)
    assert "restamped 150" in out and "unchanged 1" in out
    assert took > 0.45  # 1 s of recording at rate 2
    hs = _check_restamped(sink, "hilo/w1/human")
    assert [h.seq for h in hs] == list(range(N_PER_KEY))
    for h in hs:  # offsets scaled by 1/R: 4 ms between measurement and publication becomes 2 ms
        assert h.publish_stamp_ns - h.source_stamp_ns == pytest.approx(
            (PUB_OFFSET_NS - SRC_OFFSET_NS) / 2, abs=2
        )
    steps = [b.source_stamp_ns - a.source_stamp_ns for a, b in zip(hs, hs[1:], strict=False)]
    assert steps == [pytest.approx(DT_NS / 2, abs=2)] * len(steps)
    # The other keys are on the same timeline: 1 ms after w1/human in the recording, 0.5 ms here.
    h10 = sink.headers("hilo/w10/human")
    assert h10[0][1].source_stamp_ns - hs[0].source_stamp_ns == pytest.approx(500_000, abs=2)
    # The text sample went out unchanged.
    assert [p for _, _, k, p, _ in sink.got if k == "hilo/w1/note"] == [b"plain text"]


def test_play_loop_restamps_every_pass(router, offline_file):
    path, _ = offline_file
    with Bus(service="sink") as bus:
        sink = _Sink(bus, "hilo/w1/cmd")
        play = ["play", str(path), "--rate", "5", "--loop", "--allow-commands"]  # hilo/w1/cmd: a command
        proc = spawn([*play, "--wait-subscribers", "5", "--no-progress"])
        seq0 = lambda: sum(1 for _, wall, k, p, e in sink.got if m.decode(p, e).header.seq == 0)  # noqa: E731
        assert wait_for(lambda: seq0() >= 3, timeout=20), proc.stderr.read()
        assert stop(proc, timeout=10) == 0
    out = proc.stdout.read()
    assert "pass(es)" in out
    hs = _check_restamped(sink, "hilo/w1/cmd")
    starts = [i for i, h in enumerate(hs) if h.seq == 0]
    assert len(starts) >= 3
    # Each pass starts a new timeline: its first stamp is later than the last one of the pass before.
    for s in starts[1:]:
        assert hs[s].source_stamp_ns > hs[s - 1].source_stamp_ns
        assert hs[s].seq == 0 and hs[s - 1].seq == N_PER_KEY - 1


def test_play_leaves_actuator_commands_out_unless_allowed(router, offline_file):
    """Restamped as fresh, a recorded `cmd` or `torque` would move a live robot: by default they are
    skipped, said once with the count; --allow-commands plays them."""
    path, _ = offline_file
    with Bus(service="sink") as bus:
        sink = _Sink(bus, "hilo/**")
        proc = spawn(["play", str(path), "--rate", "0", "--wait-subscribers", "5", "--no-progress"])
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert wait_for(lambda: len(sink.got) >= 2 * N_PER_KEY + 1, timeout=5)
        time.sleep(0.2)
    assert {k for _, _, k, _, _ in sink.got} == {"hilo/w1/human", "hilo/w10/human", "hilo/w1/note"}
    assert f"played {2 * N_PER_KEY + 1} messages" in out
    said = [ln for ln in err.splitlines() if "actuator commands" in ln]
    assert said == [
        f"hilo play: skipped {N_PER_KEY} actuator commands on hilo/w1/cmd (--allow-commands plays them)"
    ]
    assert "--allow-commands" in spawn(["play", "--help"]).communicate(timeout=20)[0]


def test_player_judges_commands_by_the_key_they_go_out_on(tmp_path):
    import threading

    from hilo.tools.play import Player

    path = tmp_path / "cmds.mcap"
    with McapWriter(path) as w:
        for i in range(10):
            w.write_message("hilo/w1/cmd", m.VelocityCommand(v=0.1), log_time_ns=10**9 + i)
            w.write_message("hilo/a1/torque", m.TorqueCommand(), log_time_ns=10**9 + i)
            w.write_message("hilo/a1/joint", m.JointState(), log_time_ns=10**9 + i)
    for remaps, allow, played in (
        ([], False, {"hilo/a1/joint"}),
        ([("hilo/w1", "hilo/w2")], False, {"hilo/a1/joint"}),  # still a command key after --remap
        ([], True, {"hilo/w1/cmd", "hilo/a1/torque", "hilo/a1/joint"}),
    ):
        bus = _FakeBus()
        player = Player(bus, path, rate=0.0, remaps=remaps, allow_commands=allow)
        assert player.planned_keys() == sorted(played) and player.planned_count() == 10 * len(played)
        st = player.run(threading.Event(), show_progress=False)
        assert {k for _, _, k, _, _ in bus.log} == played and st.played == 10 * len(played)
        assert st.skipped_commands == 30 - 10 * len(played)


def test_player_leaves_weights_out_unless_allowed(tmp_path):
    """A day-old recording's policy weights went out restamped as fresh: a live planner would install
    the recording's model and restart on it. Withheld like commands, unless --allow-weights."""
    import threading

    from hilo.tools.play import Player

    path = tmp_path / "weights.mcap"
    with McapWriter(path) as w:
        for i in range(3):
            msg = m.ModelWeights(model="policy", version=7 + i, sha256="0" * 64)
            w.write_message("hilo/w1/weights/policy", msg, log_time_ns=10**9 + i)
            w.write_message("hilo/w1/odom", m.Odometry(), log_time_ns=10**9 + i)
    for allow, played in ((False, {"hilo/w1/odom"}), (True, {"hilo/w1/odom", "hilo/w1/weights/policy"})):
        bus = _FakeBus()
        player = Player(bus, path, rate=0.0, allow_weights=allow)
        assert player.planned_keys() == sorted(played)
        st = player.run(threading.Event(), show_progress=False)
        assert {k for _, _, k, _, _ in bus.log} == played
        assert st.skipped_weights == (0 if allow else 3)


@pytest.mark.parametrize(
    "remap", ["hilo/w1=hilo/w1/**", "hilo=**", "hilo/w1/cmd=hilo/w1/c$*", "hilo/w1=hilo//b"]
)
def test_a_remap_onto_no_key_is_refused_before_anything_is_played(tmp_path, remap):
    """A remap onto a wildcard reached drive's command subscriber past the command check (all 20
    VelocityCommands received); onto an invalid key it crashed mid-run. Both exit 2 at once."""
    path = tmp_path / "cmds.mcap"
    with McapWriter(path) as w:
        w.write_message("hilo/w1/cmd", m.VelocityCommand(v=0.1), log_time_ns=10**9)
    proc = spawn(["play", str(path), "--remap", remap, "--wait-subscribers", "0"])
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and "is not a key prefix" in err and "Traceback" not in err


def test_a_recording_with_topics_that_are_no_key_says_how_to_remap_them(router, tmp_path):
    """A ROS-style topic (/robot/odom) crashed play with a Zenoh error at its first put, and with --keys
    at parsing: now exit 2 saying to remap it, and with the remap it plays."""
    path = tmp_path / "ros.mcap"
    with McapWriter(path) as w:
        for i in range(5):
            w.write_message("/robot/odom", m.Odometry(), log_time_ns=10**9 + i)
    for extra in ([], ["--keys", "hilo/**"]):
        proc = spawn(["play", str(path), "--wait-subscribers", "0", *extra])
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 2 and "--remap /robot=robot" in err and "Traceback" not in err, err
    out = _play([str(path), "--remap", "/robot=hilo/r1", "--rate", "0"])
    assert "played 5 messages" in out
    # with --keys leaving such a topic out, the rest plays
    mixed = tmp_path / "mixed.mcap"
    with McapWriter(mixed) as w:
        for i in range(5):
            w.write_message("/tf", m.Odometry(), log_time_ns=10**9 + i)
            w.write_message("hilo/r1/odom", m.Odometry(), log_time_ns=10**9 + i)
    assert "played 5 messages" in _play([str(mixed), "--keys", "hilo/r1/odom", "--rate", "0"])


def test_play_start_keys_remap(router, offline_file):
    path, t0 = offline_file
    with Bus(service="sink") as bus:
        sink = _Sink(bus, "hilo/**")
        _play([str(path), "--start", "0.5", "--keys", "hilo/*/human", "--remap", "hilo/w1=hilo/w2"])
        expect = N_PER_KEY - 25  # log times >= t0 + 0.5 s
        assert wait_for(lambda: len(sink.got) >= 2 * expect, timeout=5)
        time.sleep(0.1)
    keys = {k for _, _, k, _, _ in sink.got}
    assert keys == {"hilo/w2/human", "hilo/w10/human"}  # w10 is not under the prefix hilo/w1
    for k in keys:
        hs = _check_restamped(sink, k)
        assert [h.seq for h in hs] == list(range(25, N_PER_KEY))
    # After --start the timeline starts anew: the first message played carries a fresh stamp (not
    # one 0.5 s old, as a timeline kept from the file's start would give).
    first_wall, first = sink.headers("hilo/w2/human")[0]
    assert first_wall - first.publish_stamp_ns < 250_000_000


def test_play_rate0_as_fast_as_the_bus_takes_it(router, tmp_path):
    path = tmp_path / "many.mcap"
    n = 3000
    t0 = m.now_ns() - 10**9 * 100
    with McapWriter(path) as w:
        for i in range(n):
            msg = m.Odometry()
            msg.header.seq = i
            msg.header.source_stamp_ns = t0 + i * 10_000_000 + SRC_OFFSET_NS
            msg.header.publish_stamp_ns = t0 + i * 10_000_000
            w.write_message("hilo/fast/odom", msg, log_time_ns=t0 + i * 10_000_000)
    with Bus(service="sink") as bus:
        sink = _Sink(bus, "hilo/fast/**")
        t = time.monotonic()
        _play([str(path), "--rate", "0"])
        took = time.monotonic() - t
        assert wait_for(lambda: len(sink.got) >= n, timeout=5)
    assert took < 10  # 30 s of recording
    hs = _check_restamped(sink, "hilo/fast/odom")
    assert [h.seq for h in hs] == list(range(n))
    assert all(h.publish_stamp_ns - h.source_stamp_ns == -SRC_OFFSET_NS for h in hs)  # offset kept


# -- kill -9 and repair ------------------------------------------------------------------------


def test_kill9_leaves_a_readable_file_and_repair_makes_it_whole(router, tmp_path):
    out = tmp_path / "killed.mcap"
    rec = _start_recorder(tmp_path, out, "hilo/k9/**")
    sent: list[bytes] = []
    with Bus(service="test") as bus:
        pub = bus.publisher("hilo/k9/human", block=True)
        _wait_matched(pub)
        t_kill = None
        rate_hz = 0.0
        t0 = time.monotonic()
        i = 0
        while time.monotonic() - t0 < 2.6:  # bounded: 2.6 s at 200 Hz
            msg = m.HumanState(confidence=0.5)
            msg.com.x = i
            pub.put(msg)
            sent.append(msg.SerializeToString())
            i += 1
            if t_kill is None and time.monotonic() - t0 > 2.2:
                os.killpg(rec.pid, signal.SIGKILL)
                t_kill = len(sent)
                rate_hz = t_kill / (time.monotonic() - t0)
            time.sleep(0.005)
    rec.wait(5)
    assert rec.returncode == -signal.SIGKILL
    assert read_summary(out) is None  # no summary: the file was cut short
    result = mcap_io.ReadResult()
    got = [e.payload for e in mcap_io.iter_entries(out, result=result)]
    assert not result.complete
    assert got == sent[: len(got)]  # a prefix, in order
    lost = t_kill - len(got)
    print(
        f"\nkill -9 after {t_kill} messages at {rate_hz:.0f} Hz: {len(got)} readable, {lost} lost "
        f"({lost / rate_hz:.2f} s)"
    )
    assert 0 <= lost <= rate_hz * 1.0  # at most ~1 s (chunks close every 0.5 s)

    # `hilo record --repair` rewrites it whole, and keeps the original beside it.
    killed = out.read_bytes()
    proc = spawn(["record", "--repair", str(out), "--json"])
    o, e = proc.communicate(timeout=30)
    assert proc.returncode == 0, e
    assert json.loads(o.splitlines()[-1])["backup"] == str(out) + ".bak"
    assert (tmp_path / "killed.mcap.bak").read_bytes() == killed
    summary = read_summary(out)
    assert summary is not None and summary.statistics.message_count == len(got)
    assert [r.payload for r in iter_messages(out)] == got
    res = mcap_io.ReadResult()
    assert len(list(mcap_io.iter_records(out, res))) > 0 and res.complete


def test_record_duration_stops_by_itself(router, tmp_path):
    out = tmp_path / "short.mcap"
    proc = spawn(["record", "-o", str(out), "hilo/nobody/**", "--duration", "0.5"])
    o, e = proc.communicate(timeout=20)
    assert proc.returncode == 0, e
    assert "received 0, written 0, dropped 0" in o
    s = read_summary(out)
    assert s is not None and s.statistics.message_count == 0


def _one_line_error(proc, rc: int, *needles: str) -> str:
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == rc, (proc.returncode, out, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert all(n in err for n in needles), err
    return err


def test_record_refuses_an_existing_file_unless_force(router, tmp_path):
    old = tmp_path / "old.mcap"
    data = _recording(old)
    _one_line_error(
        spawn(["record", "-o", str(old), "hilo/nobody/**", "--duration", "0.3"]), 2, "exists", "--force"
    )
    assert old.read_bytes() == data  # untouched
    proc = spawn(["record", "-o", str(old), "hilo/nobody/**", "--duration", "0.3", "--force"])
    o, e = proc.communicate(timeout=20)
    assert proc.returncode == 0, e
    assert read_summary(old).statistics.message_count == 0  # overwritten, as asked
    help_text = spawn(["record", "--help"]).communicate(timeout=20)[0]
    assert "--force" in help_text


def test_record_opens_its_file_before_the_bus_and_says_what_is_wrong_with_it(tmp_path):
    """No router here: with a Zenoh config that does not exist, only the file's error can show up
    first, and where the file is fine but the bus is not, no file is left behind."""
    no_bus = ["--zenoh-config", str(tmp_path / "no-such-zenoh.json5"), "--duration", "0.3"]
    _one_line_error(spawn(["record", "-o", str(tmp_path), "hilo/x/**", *no_bus]), 2, "is a directory")
    unwritable = tmp_path / "ro"
    unwritable.mkdir(mode=0o555)
    if os.geteuid() == 0:  # root writes into a mode-555 directory; nobody creates files in /sys
        unwritable = Path("/sys")
    target = unwritable / "rec.mcap"
    _one_line_error(spawn(["record", "-o", str(target), "hilo/x/**", *no_bus]), 2, "Permission denied")
    assert not target.exists()
    fresh = tmp_path / "fresh.mcap"
    _one_line_error(spawn(["record", "-o", str(fresh), "hilo/x/**", *no_bus]), 1, "cannot open the bus")
    assert not fresh.exists()


class _FakePub:
    def __init__(self, key: str, log: list):
        self.key, self._log = key, log

    def put(self, payload: bytes, encoding: str | None = None) -> None:
        self._log.append((time.monotonic(), m.now_ns(), self.key, payload, encoding))

    def has_subscribers(self) -> bool:
        return True


class _FakeBus:
    def __init__(self):
        self.log: list = []

    def raw_publisher(self, key: str, **kw) -> _FakePub:
        return _FakePub(key, self.log)


def test_player_restamps_a_type_known_only_by_its_schema(tmp_path):
    """A recording from another build: its type is not in this registry, but its schema describes it."""
    import threading

    from google.protobuf import descriptor_pb2
    from mcap.writer import Writer

    from hilo.tools.play import Player

    fdp = descriptor_pb2.FileDescriptorProto(
        name="other/foo.proto", package="other", syntax="proto3", dependency=["hilo_proto/v1/header.proto"]
    )
    foo = fdp.message_type.add(name="Foo")
    foo.field.add(name="header", number=1, type=11, type_name=".hilo.v1.Header", label=1)
    foo.field.add(name="x", number=2, type=1, label=1)
    fds = descriptor_pb2.FileDescriptorSet()
    m.Header.DESCRIPTOR.file.CopyToProto(fds.file.add())
    fds.file.append(fdp)
    path = tmp_path / "other.mcap"
    t0 = 10**18
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("other.Foo", "protobuf", fds.SerializeToString())
        cid = w.register_channel("hilo/x1/foo", "protobuf", sid)
        for i in range(20):
            h = m.Header(
                seq=i, source_stamp_ns=t0 + i * 10_000_000 - 3_000_000, publish_stamp_ns=t0 + i * 10_000_000
            )
            payload = b"\x0a" + bytes([h.ByteSize()]) + h.SerializeToString() + b"\x11" + bytes(8)
            w.add_message(cid, t0 + i * 10_000_000, payload, t0 + i * 10_000_000)
        w.finish()
    bus = _FakeBus()
    player = Player(bus, path, rate=1.0)
    st = player.run(threading.Event(), show_progress=False)
    assert st.restamped == 20 and st.played == 20
    assert [e for *_, e in bus.log] == ["application/protobuf;other.Foo"] * 20
    hs = [mcap_io.header_of(p) for _, _, _, p, _ in bus.log]
    assert [h.seq for h in hs] == list(range(20))
    for (_, wall, *_), h in zip(bus.log, hs, strict=True):
        assert h.source_stamp_ns <= h.publish_stamp_ns <= wall and wall - h.publish_stamp_ns < 50_000_000
        assert h.publish_stamp_ns - h.source_stamp_ns == 3_000_000
    # The player's own timing, without a bus: each put against its scheduled time.
    mono = [t for t, *_ in bus.log]
    err = sorted(abs((mono[i] - mono[0]) - i * 0.010) * 1e3 for i in range(20))
    print(f"\nplayer schedule error (no bus): p50 {statistics.median(err):.3f} ms, max {err[-1]:.3f} ms")
    p50_ms, bound_ms = _timing_bounds()
    assert statistics.median(err) < p50_ms and err[-1] < bound_ms


def test_play_refuses_what_is_no_recording_and_plays_what_was_cut_short(router, tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for path, why in (
        (text, "is not an MCAP file"),
        (empty, "is not an MCAP file"),
        (tmp_path, "is a directory"),
        (tmp_path / "missing.mcap", "does not exist"),
    ):
        _one_line_error(spawn(["play", str(path), "--wait-subscribers", "0", "--no-progress"]), 2, why)
    # A recording cut short still plays, up to its last whole chunk, and exits 0.
    data = _recording(tmp_path / "whole.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    readable = len(list(iter_messages(cut)))
    assert 0 < readable < 300
    with Bus(service="sink") as bus:
        sink = _Sink(bus, "hilo/arm1/**")
        proc = spawn(["play", str(cut), "--rate", "0", "--wait-subscribers", "5", "--no-progress"])
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert wait_for(lambda: len(sink.got) >= readable, timeout=5)
    assert f"played {readable} messages" in out and "cut short" in err


def test_player_raises_on_a_file_that_is_no_recording(tmp_path):
    import threading

    from hilo.tools.play import Player

    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    with pytest.raises(mcap_io.NotMcapError, match="not an MCAP file"):
        Player(_FakeBus(), text, rate=0.0).run(threading.Event(), show_progress=False)


@pytest.mark.parametrize("rate", [1.0, 0.0])
def test_player_never_stamps_ahead_of_the_clock_nor_backwards(tmp_path, rate):
    """A recorder whose stamps lead its log times (another host's clock) and go back on a key (a
    device that reset): the replay holds each stamp at the clock and at the key's last."""
    import threading

    from hilo.tools.play import Player

    path = tmp_path / "skewed.mcap"
    t0 = m.now_ns() - 3600 * 10**9
    lead_ns, back_ns = 50_000_000, 80_000_000
    with McapWriter(path) as w:
        for i in range(20):
            lt = t0 + i * 10_000_000
            msg = m.VelocityCommand(v=0.1)
            msg.header.seq = i
            msg.header.source_stamp_ns = lt + lead_ns - (back_ns if i >= 10 else 0)  # 80 ms back at i = 10
            msg.header.publish_stamp_ns = lt + lead_ns
            w.write_message("hilo/skew/cmd", msg, log_time_ns=lt)
    bus = _FakeBus()
    st = Player(bus, path, rate=rate, allow_commands=True).run(threading.Event(), show_progress=False)
    assert st.restamped == 20
    hs = [mcap_io.header_of(p) for _, _, _, p, _ in bus.log]
    walls = [wall for _, wall, *_ in bus.log]
    for h, wall in zip(hs, walls, strict=True):
        assert 0 < h.source_stamp_ns <= h.publish_stamp_ns <= wall, (h, wall)  # not 50 ms ahead
    src = [h.source_stamp_ns for h in hs]
    assert all(b >= a for a, b in zip(src, src[1:], strict=False)), src  # held at the last, not sent back
    assert [h.seq for h in hs] == list(range(20))


class _SubscribeOnlyBus:
    """What a Recorder takes from a Bus, without Zenoh: subscriptions that deliver nothing (the test
    calls the recorder's callback itself)."""

    class _Sub:
        def undeclare(self) -> None:
            pass

    def subscribe_raw(self, _keyexpr, _callback):
        return self._Sub()


def test_recorder_drops_and_counts_what_overflows_its_queue(tmp_path):
    """Samples arriving while max_queue are already waiting for the writer are dropped and counted;
    the queued ones are all written."""
    from hilo.core.bus import RawSample
    from hilo.tools.record import RecordConfig, Recorder

    path = tmp_path / "overflow.mcap"
    rec = Recorder(_SubscribeOnlyBus(), path, ["hilo/q/**"], RecordConfig(max_queue=4))
    for i in range(10):  # the bus's callback, before the writer runs: the queue fills at 4
        rec._on_sample(RawSample("hilo/q/note", f"sample {i}".encode(), "text/plain"))
    rec.start()
    st = rec.stop()
    assert (st.written, st.dropped) == (4, 6)
    assert [r.payload for r in iter_messages(path)] == [f"sample {i}".encode() for i in range(4)]


def test_a_full_disk_is_said_and_counted_and_the_recorder_still_closes(tmp_path):
    """ENOSPC on a chunk flush killed the writer thread (the recorder went on receiving into a queue
    nobody emptied) and on close raised a traceback: no summary, no --json. Now the error is kept,
    what comes after is dropped and counted, and stop() returns its stats."""
    import time as _time

    from hilo.core.bus import RawSample
    from hilo.tools.mcap_io import McapWriter as Writer
    from hilo.tools.record import RecordConfig, Recorder

    class _FullDisk(Writer):
        def maybe_flush(self, now):
            raise OSError(28, "No space left on device")

        def close(self):
            raise OSError(28, "No space left on device")

    path = tmp_path / "full.mcap"
    rec = Recorder(_SubscribeOnlyBus(), path, ["hilo/q/**"], RecordConfig(), writer=_FullDisk(path))
    rec.start()
    assert wait_for(lambda: rec._failed, timeout=5)  # the idle loop's flush failed
    for i in range(5):
        rec._on_sample(RawSample("hilo/q/note", f"sample {i}".encode(), "text/plain"))
    _time.sleep(0.05)
    st = rec.stop()
    assert rec._thread is not None and not rec._thread.is_alive()
    assert "No space left on device" in rec.error and st.dropped == 5


# -- repair: what it must not destroy ----------------------------------------------------------


def _recording(path: Path, n: int = 300) -> bytes:
    with McapWriter(path, chunk_size=2048) as w:
        for i in range(n):
            msg = m.JointState(theta=0.01 * i)
            msg.header.seq = i
            w.write_message("hilo/arm1/joint", msg, log_time_ns=1_000_000 + i)
    return path.read_bytes()


def test_repair_replaces_nothing_it_cannot_read_and_leaves_no_temporary_file(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for path, why in ((text, "magic"), (empty, "ends before its first record")):
        before = path.read_bytes()
        with pytest.raises(mcap_io.NotMcapError, match=why):
            mcap_io.repair(path)
        assert path.read_bytes() == before
    with pytest.raises(FileNotFoundError):
        mcap_io.repair(tmp_path / "missing.mcap")
    with pytest.raises(IsADirectoryError):
        mcap_io.repair(tmp_path)
    with pytest.raises(mcap_io.NotMcapError):  # nor into a destination
        mcap_io.repair(text, tmp_path / "copy.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.mcap", "notes.mcap"]


def test_repair_leaves_a_complete_file_and_keeps_every_original_it_replaces(tmp_path):
    whole = tmp_path / "whole.mcap"
    data = _recording(whole)
    res = mcap_io.repair(whole)
    assert res["was_complete"] and not res["replaced"] and res["backup"] is None
    assert whole.read_bytes() == data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["whole.mcap"]

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    os.chmod(cut, 0o640)
    res = mcap_io.repair(cut)
    assert res["replaced"] and not res["was_complete"] and res["backup"] == str(cut) + ".bak"
    assert (tmp_path / "cut.mcap.bak").read_bytes() == data[: len(data) // 2]
    assert read_summary(cut).statistics.message_count == res["messages"] > 0
    assert os.stat(cut).st_mode & 0o777 == 0o640  # the original's permissions, not the temporary's
    # Cut again and repaired again: the first backup stays, the second original goes beside it.
    repaired = cut.read_bytes()
    cut.write_bytes(repaired[: len(repaired) // 2])
    assert mcap_io.repair(cut)["backup"] == str(cut) + ".bak.1"
    assert (tmp_path / "cut.mcap.bak").read_bytes() == data[: len(data) // 2]
    assert (tmp_path / "cut.mcap.bak.1").read_bytes() == repaired[: len(repaired) // 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "cut.mcap",
        "cut.mcap.bak",
        "cut.mcap.bak.1",
        "whole.mcap",
    ]


def test_record_repair_says_why_in_one_line_and_exits_non_zero(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    for path, why in ((text, "is not an MCAP file"), (tmp_path / "missing.mcap", "No such file")):
        proc = spawn(["record", "--repair", str(path)])
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 1, (out, err)
        assert len(err.strip().splitlines()) == 1 and why in err and "Traceback" not in err, err
    assert text.read_text() == "not a recording\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.mcap"]


# -- the API alone ------------------------------------------------------------------------------


def test_writer_and_tolerant_reader_without_a_bus(tmp_path):
    path = tmp_path / "w.mcap"
    with McapWriter(path, chunk_size=4096) as w:
        for i in range(500):
            msg = m.JointState(theta=0.001 * i)
            msg.header.seq = i
            msg.header.source_stamp_ns = 1_000 + i
            msg.header.publish_stamp_ns = 2_000 + i
            w.write_message("hilo/arm1/joint", msg, log_time_ns=3_000 + i)
        w.write("hilo/arm1/raw", b"\x00\x01", "zenoh/bytes", 4_000)
        w.write("hilo/arm1/json", b'{"a": 1}', "application/json", 4_001)
    msgs = list(iter_messages(path))
    assert len(msgs) == 502
    assert msgs[0].publish_time_ns == 2_000 and msgs[0].log_time_ns == 3_000
    assert [x.key for x in iter_messages(path, keys="hilo/arm1/js$*")] == ["hilo/arm1/json"]
    assert len(list(iter_messages(path, keys=["hilo/*/joint"]))) == 500
    s = read_summary(path)
    enc = {c.topic: c.message_encoding for c in s.channels.values()}
    assert enc == {"hilo/arm1/joint": "protobuf", "hilo/arm1/raw": "zenoh/bytes", "hilo/arm1/json": "json"}
    # Cut anywhere: what is read is a prefix of what was written, and never raises.
    data = path.read_bytes()
    for cut in (10, len(data) // 3, len(data) // 2 + 7, len(data) - 20):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        got = list(iter_messages(part))
        assert got == msgs[: len(got)]
    assert len(list(iter_messages(tmp_path / f"cut{len(data) - 20}.mcap"))) == 502
    with pytest.raises(ValueError):
        list(iter_messages(path, keys="hilo/arm1/j*"))  # Zenoh spells it j$*
    assert mcap_io.header_of(b"\x0a\x05garbage") is None and mcap_io.header_of(b"") is None


# -- load ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_recorder_keeps_20k_msgs_per_s_of_1kib_for_10s():
    from hilo.tools.record_bench import measure_recorder_rate

    r = measure_recorder_rate(20_000, 1024, 10.0)
    print(f"\nrecorder load: {json.dumps(r)}")
    assert r["sent_count"] == 200_000
    assert r["payload_bytes_count"] >= 1024
    assert r["lost_count"] == 0 and r["dropped_count"] == 0 and r["duplicate_count"] == 0
    assert r["written_count"] == r["received_count"] == 200_000
    assert r["sustained_rate_msgs_per_s"] > 19_000
    assert r["file_complete_count"] == 1
    from hilo.core.report import check_metric_names

    check_metric_names(r)


def test_a_chunk_is_read_a_message_at_a_time_and_its_index_skipped(tmp_path, monkeypatch):
    """`hilo play` at rate 1 reads the file as it sends. Reaching a chunk, only the message asked for is
    parsed, and the message index after the chunk is skipped unread: a chunk of ~2,000 messages and
    its index parsed whole when the chunk was reached held its first message back 6-15 ms (the replay
    keeps to 5 ms). Every message still comes, in order."""
    from mcap.records import Message as McapMessage
    from mcap.records import MessageIndex

    path = tmp_path / "two_chunks.mcap"
    with McapWriter(path, chunk_size=64 * 1024) as w:
        for i in range(3000):
            msg = m.Odometry(x=float(i))
            msg.header.source_stamp_ns = msg.header.publish_stamp_ns = 1_000_000_000 + i * 250_000
            w.write_message("hilo/t/odom", msg)
    parsed, indexes = [0], [0]
    read_msg, read_index = McapMessage.read, MessageIndex.read

    def count_msg(*a, **kw):
        parsed[0] += 1
        return read_msg(*a, **kw)

    def count_index(*a, **kw):
        indexes[0] += 1
        return read_index(*a, **kw)

    monkeypatch.setattr(McapMessage, "read", staticmethod(count_msg))
    monkeypatch.setattr(MessageIndex, "read", staticmethod(count_index))
    entries = mcap_io.iter_entries(path)
    first = next(entries)
    assert m.Odometry.FromString(first.payload).x == 0.0 and parsed[0] == 1
    xs = [0.0] + [m.Odometry.FromString(e.payload).x for e in entries]
    assert xs == [float(i) for i in range(3000)] and parsed[0] == 3000
    assert indexes[0] == 0
    assert sum(1 for _ in mcap_io.iter_records(path)) > 3000  # several chunks: schema, channel, messages


def test_record_refuses_a_lone_bad_key_expression_before_creating_its_file(tmp_path, capsys):
    """`hilo record -o F 'hilo/walker*'`: exit 2 with the reason, and no F left behind (it crashed with a
    traceback after creating F, and the next try then refused F as existing)."""
    from hilo.tools import record

    out = tmp_path / "bad.mcap"
    with pytest.raises(SystemExit) as e:
        record.main(["-o", str(out), "hilo/walker*"])
    assert e.value.code == 2 and "invalid key expression" in capsys.readouterr().err
    assert not out.exists()


def test_a_remap_from_a_key_expression_is_refused_and_one_matching_nothing_is_said(router, offline_file):
    """--remap FROM is a literal prefix: 'hilo/*=sim' matched nothing and the replay went out on the
    recorded keys, exit 0. Now a wildcard in FROM is an error (exit 2), and a FROM that no recorded topic
    starts with is said on stderr."""
    from hilo.tools import play

    with pytest.raises(ValueError, match="not a key expression"):
        play.parse_remap(["hilo/*=sim"])
    with pytest.raises(ValueError, match="not a key expression"):
        play.parse_remap(["hilo/$*=sim"])
    assert play.parse_remap(["hilo/w1=hilo/w2"]) == [("hilo/w1", "hilo/w2")]
    path, _ = offline_file
    proc = spawn(["play", str(path), "--rate", "0", "--no-progress", "--remap", "hilo/nothere=hilo/sim"])
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0 and "no recorded topic starts with 'hilo/nothere'" in err
