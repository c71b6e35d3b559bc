"""`hilo bench chain`: does every scan reach a command? The walker's chain (sensing, intention, planner)
as real processes on a private loopback router, fed by `hilo play` of a recording's scans at
increasing rates; the fastest rate at which no scan is lost on the way to a command.

Per rate: the scans played, and of those the source stamps that came back as a human state, a
forecast and a velocity command (every stage carries its scan's source stamp downstream, so a
message is matched to its scan exactly); the latency from the scan's source stamp to the command's
arrival here, p50 and p99. A rate passes when every scan played produced a command, except those in
which the user is not tracked while the robot stands (the planner then publishes nothing, by design:
drive holds the standstill); those are counted apart. The recording
(`recordings/walker_ethucy.mcap`: 535 scans, 15 s of real ETH/UCY walking seen by the simulated
laser) has no odometry, so sensing tracks without it and the planner plans from the origin: the
work per scan is the same as live."""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from hilo.core import cli_args, keys
from hilo.core import messages as m
from hilo.core.report import emit, format_table, run_info

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[3]
RECORDING = REPO / "recordings" / "walker_ethucy.mcap"
SERVICES = ("sensing", "intention", "planner")
ROBOT = "walker1"


class _Probe:
    """Source stamps seen per stage, and when the command for each arrived (wall clock, ns)."""

    def __init__(self, bus):
        self._lock = threading.Lock()
        self.stamps: dict[str, set[int]] = {s: set() for s in ("scan", "human", "forecast", "cmd")}
        self.arrival: dict[str, dict[int, int]] = {s: {} for s in self.stamps}
        self.user_lost: set[int] = set()  # scans whose human state says the user is not tracked
        for stage, topic in (("scan", keys.SCAN), ("human", keys.HUMAN), ("forecast", keys.FORECAST),
                             ("cmd", keys.CMD)):  # fmt: skip
            bus.subscribe(keys.key(ROBOT, topic), self._on(stage), check_backwards=False)

    def _on(self, stage: str):
        def cb(msg, _key):
            now = m.now_ns()
            src = msg.header.source_stamp_ns
            with self._lock:
                self.stamps[stage].add(src)
                self.arrival[stage].setdefault(src, now)
                if stage == "human" and msg.lost:
                    self.user_lost.add(src)

        return cb

    def reset(self) -> None:
        with self._lock:
            for s in self.stamps.values():
                s.clear()
            for a in self.arrival.values():
                a.clear()
            self.user_lost.clear()

    def result(self) -> dict[str, Any]:
        with self._lock:
            scans = set(self.stamps["scan"])
            got = {s: len(scans & v) for s, v in self.stamps.items() if s != "scan"}
            no_cmd = scans - self.stamps["cmd"]
            # No command for a scan without the user while the robot stands is the design: the planner
            # publishes nothing once stopped, and drive holds. Any other scan without a command is lost.
            idle = len(no_cmd & self.user_lost)
            lat = {k: [(a[s] - s) / 1e6 for s in scans & set(a)] for k, a in self.arrival.items()}
        stage_p50 = {
            f"{k}_latency_p50_ms": float(np.median(v)) if v else float("nan") for k, v in lat.items()
        }
        lat = lat["cmd"]
        return {
            **{k: v for k, v in stage_p50.items() if not k.startswith("cmd")},
            "scans_count": len(scans),
            "human_count": got["human"],
            "forecast_count": got["forecast"],
            "cmd_count": got["cmd"],
            "user_lost_count": len(scans & self.user_lost),
            "no_cmd_user_lost_count": idle,
            "lost_count": len(no_cmd) - idle,
            "latency_p50_ms": float(np.percentile(lat, 50)) if lat else float("nan"),
            "latency_p99_ms": float(np.percentile(lat, 99)) if lat else float("nan"),
        }


def _spawn(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "hilo.cli", *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def measure(rates: list[float], recording: Path, settle_s: float = 2.0) -> list[dict[str, Any]]:
    from hilo.core.bus import ENV_CONNECT, Bus, BusConfig
    from hilo.tools.procs import free_port, terminate, wait_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", **{ENV_CONNECT: endpoint})
    router = _spawn(["router", "--listen", endpoint], env)
    procs: list[subprocess.Popen] = []
    try:
        if not wait_port(int(endpoint.rsplit(":", 1)[1]), 15.0, router):
            raise RuntimeError("the router does not listen")
        # the recording has no odometry: the planner plans from the origin, without waiting for any
        extra = {"planner": ["--set", "odom_stale_s=0"]}
        procs = [_spawn([s, "--set", f"robot={ROBOT}", *extra.get(s, [])], env) for s in SERVICES]
        with Bus(BusConfig(connect=[endpoint]), robot=ROBOT, service="bench_chain") as bus:
            probe = _Probe(bus)
            want = sorted(keys.alive(ROBOT, s) for s in SERVICES)
            deadline = time.monotonic() + 60
            while bus.alive_now(keys.alive_all(ROBOT)) != want:
                dead = [p for p in procs if p.poll() is not None]
                if dead or time.monotonic() > deadline:
                    err = dead[0].stderr.read()[-2000:] if dead else "timeout"
                    raise RuntimeError(f"the walker's services did not come up: {err}")
                time.sleep(0.2)
            rows = []
            for rate in rates:
                probe.reset()
                play = _spawn(
                    ["play", str(recording), "--rate", str(rate), "--keys", keys.key(ROBOT, keys.SCAN)], env
                )
                if play.wait(120 + 30 / rate) != 0:
                    raise RuntimeError(f"hilo play failed: {play.stderr.read()[-2000:]}")
                time.sleep(1.0)  # the last scans' commands
                dropped = dict(bus.counters.dropped)
                bus.counters.dropped.clear()
                rows.append({"rate": rate, **probe.result(), "invalid_count": sum(dropped.values())})
                if dropped:
                    log.warning("rate %s: the probe dropped invalid samples: %s (%s)", rate, dropped,
                                bus.counters.last_error)  # fmt: skip
                log.info("rate %s: %s", rate, rows[-1])
                time.sleep(settle_s)  # the planner's smooth stop; the tracker loses the user
            return rows
    finally:
        for p in procs:
            terminate(p)
        terminate(router)


def chain_metrics(rows: list[dict[str, Any]], load: float) -> dict[str, Any]:
    """The JSON metrics of `measure`'s rows: a row per rate (`by_rate/x4`); `real_time_lost_count` the
    scans lost at 1x, present only when 1x was among the rates (`real_time_runs_count` 1, else 0);
    `fastest_no_drop_rate_ratio` the fastest rate that lost none, present only when one did
    (`no_drop_rates_count` > 0). A latency of a rate that no command came back at is NaN, null in
    the JSON: there is no number for it."""
    ok = [r["rate"] for r in rows if r["scans_count"] > 0 and r["lost_count"] == 0]
    real_time = [r["lost_count"] for r in rows if r["rate"] == 1.0]
    metrics: dict[str, Any] = {
        **{f"by_rate/x{r['rate']:g}": {k: v for k, v in r.items() if k != "rate"} for r in rows},
        "real_time_runs_count": len(real_time),
        "no_drop_rates_count": len(ok),
        "load_average_before_ratio": load,  # 1-min load average (runnable processes) before the run
    }
    if real_time:
        metrics["real_time_lost_count"] = real_time[0]
    if ok:
        metrics["fastest_no_drop_rate_ratio"] = max(ok)
    return metrics


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo bench chain", description=(__doc__ or "").splitlines()[0])
    ap.add_argument(
        "--rates",
        type=cli_args.positive_floats,
        default="1,2,3,4,6",
        help="replay rates, comma-separated, in order",
    )
    ap.add_argument("--recording", type=Path, default=RECORDING)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    rates = args.rates
    if not args.recording.exists():
        ap.error(f"{args.recording} not found")
    load = os.getloadavg()[0]
    rows = measure(rates, args.recording)
    metrics = chain_metrics(rows, load)
    text = (
        "hilo bench chain: scans -> sensing -> intention -> planner -> command, real processes on one "
        f"loopback router, {args.recording.name} replayed by hilo play\n"
        + format_table([{k: (f"{v:.2f}" if isinstance(v, float) else v) for k, v in r.items()} for r in rows])
        + f"\nfastest replay rate with every scan reaching a command: {metrics.get('fastest_no_drop_rate_ratio', 'none')}"
        f"  (load average before: {load:.2f}, {os.cpu_count()} CPUs)"
    )
    emit(metrics, run_info({"rates": rates, "recording": str(args.recording)}, cpus=os.cpu_count()),
         as_json=args.json, text=text)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
