"""`hilo bench sensing`: time per scan of the leg tracker (validation to estimate), on one core.

    hilo bench sensing [--scans FILE.npz] [--repeat N] [--json]

Replays the real outdoor recording (245 beams) through PersonTracker.update and reports p50/p99/max;
also a synthetic walk in the rollator's Hokuyo UBG-04LX geometry (682 beams, 35.7 Hz) through the
tracker's rollator preset, what `hilo sensing` runs. Pins the process to one CPU while timing (torch
is not involved).
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from hilo.algorithms.legtracking import PersonTracker, ScanGeometry, TrackerConfig
from hilo.algorithms.legtracking.synth import WalkParams, raycast_circles, to_sensor, walking_legs
from hilo.core import cli_args
from hilo.core.report import emit, format_table, run_info
from hilo.data.legtracker import default_paths, load_scans

TARGET_P99_MS = 2.0  # DESIGN.md: sensing at most 2 ms per scan at p99 on one core


def _time_updates(tracker: PersonTracker, scans: np.ndarray, stamps: np.ndarray, odom=None) -> np.ndarray:
    """Per scan: (wall ms, this thread's CPU ms). On a loaded machine the wall tail includes the time
    the scheduler gave to other processes; the CPU time does not."""
    out = np.empty((scans.shape[0], 2))
    for k in range(scans.shape[0]):
        od = None if odom is None or k == 0 else odom[k]
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        tracker.update(scans[k], stamps[k], od)
        out[k, 0] = (time.perf_counter_ns() - t0) * 1e-6
        out[k, 1] = (time.thread_time_ns() - c0) * 1e-6
    return out


def synthetic_walk(n: int = 1000, seed: int = 0) -> tuple[ScanGeometry, np.ndarray, np.ndarray, np.ndarray]:
    """A user walking toward a rollator-mounted laser that moves with them (ranges, stamps, odometry)."""
    geom = ScanGeometry.hokuyo_ubg04lx()
    p = WalkParams()
    dt = 0.028
    t = np.arange(n) * dt
    a, b = walking_legs(p, t)
    v = p.stride_m * p.cadence_hz
    sensor = np.stack([v * t + 0.7, np.zeros_like(t)], axis=1)
    yaw = np.full(n, math.pi)
    la, lb = to_sensor(a, sensor, yaw), to_sensor(b, sensor, yaw)
    rng = np.random.default_rng(seed)
    poles = np.array([[2.0, 1.0], [3.0, -1.5], [1.5, -2.0]])  # clutter
    ranges = np.stack(
        [raycast_circles(geom, np.vstack([la[k], lb[k], poles]), p.leg_radius_m, 0.01, rng) for k in range(n)]
    )
    odom = np.tile([-v * dt, 0.0, 0.0], (n, 1))
    return geom, ranges, t, odom


def _stats(ms: np.ndarray) -> dict[str, float]:
    wall, cpu = ms[:, 0], ms[:, 1]
    return {
        "scan_p50_ms": float(np.percentile(wall, 50)),
        "scan_p99_ms": float(np.percentile(wall, 99)),
        "scan_max_ms": float(wall.max()),
        "scan_cpu_p50_ms": float(np.percentile(cpu, 50)),
        "scan_cpu_p99_ms": float(np.percentile(cpu, 99)),
        "scans_count": int(wall.size),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--scans",
        type=cli_args.existing_file,
        help="recorded scans (.npz); default: the shared outdoor recording",
    )
    ap.add_argument("--repeat", type=cli_args.positive_int, default=1, help="passes over the recording")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    scans = str(args.scans or default_paths()[0])
    cpu = None
    if hasattr(os, "sched_setaffinity"):
        old = os.sched_getaffinity(0)
        cpu = min(old)
        os.sched_setaffinity(0, {cpu})
    try:
        rec = load_scans(scans)
        geom = ScanGeometry(rec.angle_min, rec.angle_increment, rec.n_beams, rec.range_min, rec.range_max)
        real = []
        for _ in range(max(1, args.repeat)):
            real.append(_time_updates(PersonTracker(geom, TrackerConfig()), rec.ranges, rec.stamp_s))
        real_ms = np.concatenate(real, axis=0)
        sgeom, sr, st, so = synthetic_walk()
        syn_ms = _time_updates(PersonTracker(sgeom, TrackerConfig.rollator()), sr, st, so)
    finally:
        if cpu is not None:
            os.sched_setaffinity(0, old)
    metrics = {
        f"real_{geom.n_beams}_beams": _stats(real_ms),
        f"rollator_{sgeom.n_beams}_beams": _stats(syn_ms),
    }
    rows = [{"scans": k, **v} for k, v in metrics.items()]
    ok = all(v["scan_p99_ms"] <= TARGET_P99_MS for v in metrics.values())
    ok_cpu = all(v["scan_cpu_p99_ms"] <= TARGET_P99_MS for v in metrics.values())
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    text = (
        f"sensing time per scan on one core (cpu {cpu}, load average {load:.2f}); target p99 <= "
        f"{TARGET_P99_MS} ms: wall {'met' if ok else 'NOT met'}, CPU time {'met' if ok_cpu else 'NOT met'}\n"
        + format_table(rows)
    )
    emit(
        metrics,
        run_info(files=[scans], cpu=cpu, repeat=args.repeat, load_average=load),
        as_json=args.json,
        text=text,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
