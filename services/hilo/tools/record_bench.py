"""How fast `hilo record` keeps up: a publisher process floods one key, a `hilo record` process records
it, and the file is checked message by message (every header seq must be there, once).

`measure_recorder_rate(rate_hz, payload_bytes, seconds)` runs it on loopback (its own `hilo router`
on an ephemeral port unless given an endpoint) and returns the counts; `hilo bench bus` reports them.
The publisher is `python -m hilo.tools.record_bench publish ...` (blocking congestion control: the
publisher waits rather than drops, so what is lost is lost by the recorder)."""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hilo.core import keys
from hilo.core import messages as m
from hilo.tools.procs import free_port, terminate, wait_port

log = logging.getLogger(__name__)

_REPO = Path(__file__).resolve().parents[3]


def load_payload_body(payload_bytes: int) -> bytes:
    """The bytes after the header of an EmgRawBlock of about payload_bytes in all (a 1 KiB block is
    about 240 float samples: a realistic raw EMG message at 250 Hz x 4 channels x 0.24 s)."""
    header_len = len(load_payload(b"", 1 << 20, m.now_ns()))
    n = max(1, (payload_bytes - header_len - 17) // 4)  # 17: rate, channel name, samples' tag+length
    samples = [0.05 * ((i * 37) % 101 - 50) for i in range(n)]  # varied, so zstd has work to do
    body = m.EmgRawBlock(sample_rate_hz=250.0, channels=["ch0"], samples=samples)
    return body.SerializeToString()


def load_payload(body: bytes, seq: int, now_ns: int) -> bytes:
    """A valid EmgRawBlock serialization: header field (seq, stamps) followed by the prebuilt body."""
    h = m.Header(seq=seq, source_stamp_ns=now_ns, publish_stamp_ns=now_ns, frame_id="emg").SerializeToString()
    return b"\x0a" + _varint(len(h)) + h + body


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def publish_load(key: str, rate_hz: float, payload_bytes: int, seconds: float, wait_s: float = 10.0) -> dict:
    """Publish rate_hz messages of ~payload_bytes on key for `seconds` (paced on the monotonic clock,
    blocking congestion control); waits up to wait_s for a subscriber first."""
    from hilo.core.bus import Bus

    body = load_payload_body(payload_bytes)
    enc = m.encoding_of(m.EmgRawBlock)
    total = int(round(rate_hz * seconds))
    with Bus(service="record-bench") as bus:
        pub = bus.raw_publisher(key, block=True, express=False)
        deadline = time.monotonic() + wait_s
        while not pub.has_subscribers() and time.monotonic() < deadline:
            time.sleep(0.01)
        matched = pub.has_subscribers()
        time.sleep(0.2)  # let the routes of all of the subscriber's links settle
        put = pub.put
        t0 = time.monotonic()
        i = 0
        while i < total:
            due = min(total, int((time.monotonic() - t0) * rate_hz) + 1)
            if i >= due:
                time.sleep(0.0003)
                continue
            now = time.time_ns()
            while i < due:
                put(load_payload(body, i, now), enc)
                i += 1
        elapsed = time.monotonic() - t0
        time.sleep(0.3)  # let Zenoh's batches leave before the session closes
    return {
        "sent": i,
        "elapsed_s": elapsed,
        "rate_hz": i / elapsed if elapsed > 0 else 0.0,
        "payload_bytes": len(load_payload(body, max(total - 1, 0), m.now_ns())),
        "matched": matched,
    }


def _spawn(argv: list[str], env: dict[str, str], stdout, stderr) -> subprocess.Popen:
    full = dict(os.environ)
    full.update(env)
    paths = [str(_REPO / "services"), str(_REPO / "proto")]
    if full.get("PYTHONPATH"):
        paths.append(full["PYTHONPATH"])
    full["PYTHONPATH"] = os.pathsep.join(paths)
    return subprocess.Popen(argv, env=full, stdout=stdout, stderr=stderr, start_new_session=True)


def measure_recorder_rate(
    rate_hz: float = 20_000,
    payload_bytes: int = 1024,
    seconds: float = 10.0,
    *,
    endpoint: str | None = None,
    workdir: str | Path | None = None,
    keep_file: bool = False,
) -> dict:
    """Run a `hilo record` process against a publisher process; returns sent/received/written/lost
    counts and the sustained rate (metric names with their units, numbers only). Loopback only;
    bounded by timeouts throughout."""
    from hilo.tools.mcap_io import header_of, iter_messages, read_summary

    hilo = [sys.executable, "-m", "hilo.cli"]
    tmp = tempfile.TemporaryDirectory(prefix="hilo-recbench-", dir=workdir)
    d = Path(tmp.name)
    out_file = d / "bench.mcap"
    key = keys.key(f"bench{os.getpid()}", keys.EMG_RAW)
    procs: list[subprocess.Popen] = []
    router = None
    try:
        if endpoint is None:
            port = free_port()
            endpoint = f"tcp/127.0.0.1:{port}"
            router = _spawn(
                hilo + ["router", "--listen", endpoint], {}, subprocess.DEVNULL, subprocess.DEVNULL
            )
            procs.append(router)
            if not wait_port(port, 10):
                raise RuntimeError("hilo router did not start")
        env = {"HILO_ZENOH_CONNECT": endpoint, "PYTHONUNBUFFERED": "1"}
        rec_err = open(d / "record.err", "w+")  # noqa: SIM115 (closed below)
        rec_out = open(d / "record.out", "w+")  # noqa: SIM115
        rec = _spawn(hilo + ["record", "-o", str(out_file), key, "--json"], env, rec_out, rec_err)
        procs.append(rec)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and rec.poll() is None:
            if "recording " in (d / "record.err").read_text():
                break
            time.sleep(0.05)
        else:
            raise RuntimeError("hilo record did not start: " + (d / "record.err").read_text()[-2000:])
        pub = _spawn(
            [sys.executable, "-m", "hilo.tools.record_bench", "publish", "--key", key,
             "--rate", str(rate_hz), "--bytes", str(payload_bytes), "--seconds", str(seconds)],
            env, subprocess.PIPE, subprocess.PIPE,
        )  # fmt: skip
        procs.append(pub)
        try:
            pout, perr = pub.communicate(timeout=seconds * 3 + 30)
        except subprocess.TimeoutExpired:
            terminate(pub)
            raise RuntimeError("publisher did not finish in time") from None
        if pub.returncode != 0:
            raise RuntimeError(f"publisher failed: {perr.decode()[-2000:]}")
        sent = json.loads(pout.decode().strip().splitlines()[-1])
        time.sleep(0.5)  # the last samples in flight
        terminate(rec, timeout_s=60)
        rec_out.seek(0)
        lines = [ln for ln in rec_out.read().splitlines() if ln.startswith("{")]
        rec_out.close()
        rec_err.close()
        if not lines:
            raise RuntimeError("hilo record printed no counts: " + (d / "record.err").read_text()[-2000:])
        counts = json.loads(lines[-1])
        seqs = set()
        n_file = 0
        t_first = t_last = 0
        for msg in iter_messages(out_file):
            h = header_of(msg.payload)
            if h is None:
                continue
            n_file += 1
            seqs.add(h.seq)
            if n_file == 1:
                t_first = msg.log_time_ns
            t_last = msg.log_time_ns
        complete = read_summary(out_file) is not None
        span = (t_last - t_first) / 1e9
        lost = sent["sent"] - len(seqs)
        # Names end in their unit (hilo.core.report): `hilo bench bus` can emit them as they are.
        result = {
            "target_rate_msgs_per_s": float(rate_hz),
            "payload_bytes_count": sent["payload_bytes"],
            "duration_s": float(seconds),
            "sent_count": sent["sent"],
            "publish_rate_msgs_per_s": sent["rate_hz"],
            "received_count": counts["received"],
            "written_count": counts["written"],
            "dropped_count": counts["dropped"],
            "in_file_count": n_file,
            "duplicate_count": n_file - len(seqs),
            "lost_count": lost,
            "lost_frac": lost / sent["sent"] if sent["sent"] else 0.0,
            "sustained_rate_msgs_per_s": (n_file - 1) / span if span > 0 else 0.0,
            "peak_queue_count": counts["max_queue"],
            "file_bytes_count": out_file.stat().st_size,
            "file_complete_count": int(complete),
        }
        if keep_file:
            kept = Path(workdir or ".") / f"recbench-{os.getpid()}.mcap"
            out_file.replace(kept)
            log.info("recording kept in %s", kept)
        return result
    finally:
        for p in reversed(procs):
            terminate(p)
        tmp.cleanup()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m hilo.tools.record_bench", description=__doc__.split("\n\n")[0]
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    pp = sub.add_parser("publish", help="the load publisher (one process)")
    pp.add_argument("--key", required=True)
    pp.add_argument("--rate", type=float, default=20_000)
    pp.add_argument("--bytes", type=int, default=1024)
    pp.add_argument("--seconds", type=float, default=10.0)
    pp.add_argument("--wait", type=float, default=10.0, help="seconds to wait for a subscriber")
    mp = sub.add_parser("measure", help="recorder vs publisher, on a private loopback router")
    mp.add_argument("--rate", type=float, default=20_000)
    mp.add_argument("--bytes", type=int, default=1024)
    mp.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    if args.cmd == "publish":
        print(json.dumps(publish_load(args.key, args.rate, args.bytes, args.seconds, args.wait)))
    else:
        print(json.dumps(measure_recorder_rate(args.rate, args.bytes, args.seconds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
