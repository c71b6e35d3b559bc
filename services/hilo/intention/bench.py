"""`hilo bench intention`: time per forecast of `IntentionPredictor.update` (HuMIM + coupling) on
one CPU thread, p50 and p99, on a real walking trial replayed state by state."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

from hilo.core import cli_args
from hilo.core.report import emit, run_info
from hilo.intention.predictor import WEIGHTS_DIR, IntentionPredictor

log = logging.getLogger(__name__)


def _inputs(n: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """States and coupling features to replay: a real trial when the data is there, else a
    synthetic 1.2 m/s walk with 2 Hz sway (the timing does not depend on the values)."""
    try:
        from hilo.intention import coupling_data as cd
        from hilo.intention import data as idata

        tr = idata.walking_split().test[0]
        s = idata.states(tr)
        c = cd.coupling_series(tr)
        reps = int(np.ceil(n / len(s)))
        offs = np.repeat(np.arange(reps), len(s))[:, None] * (s[-1, 0:2] - s[0, 0:2])
        s = np.tile(s, (reps, 1))
        s[:, 0:2] += offs
        return s[:n], np.tile(c, (reps, 1))[:n], [tr.source]
    except Exception as e:  # noqa: BLE001 - any missing data: fall back to synthetic input
        log.info("bench on synthetic states (%s)", e)
        t = 0.028 * np.arange(n)
        s = np.stack(
            [1.2 * t, 0.02 * np.sin(4 * np.pi * t), np.full(n, 1.2), 0.08 * np.pi * np.cos(4 * np.pi * t)], 1
        )
        c = np.stack([np.full(n, 0.7), np.zeros(n), np.full(n, 1.3), np.zeros(n)], 1)
        return s, c, []


def bench(pred: IntentionPredictor, n: int = 2000, warmup: int = 100) -> dict[str, float]:
    s, c, _ = _inputs(n + warmup)
    wall, cpu = [], []
    for i in range(n + warmup):
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        pred.update("bench", s[i], c[i])
        cpu.append(time.thread_time_ns() - c0)
        wall.append(time.perf_counter_ns() - t0)
    w, c = np.asarray(wall[warmup:]) / 1e6, np.asarray(cpu[warmup:]) / 1e6
    # wall time is what the service sees; CPU time of this thread is the same work without the
    # waits of a core shared with other processes (on a loaded machine the two differ)
    return {
        "forecast_p50_ms": float(np.percentile(w, 50)),
        "forecast_p99_ms": float(np.percentile(w, 99)),
        "forecast_max_ms": float(w.max()),
        "forecast_cpu_p50_ms": float(np.percentile(c, 50)),
        "forecast_cpu_p99_ms": float(np.percentile(c, 99)),
        "forecasts_count": int(len(w)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo bench intention", description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=cli_args.existing_dir, default=WEIGHTS_DIR)
    ap.add_argument("-n", type=cli_args.positive_int, default=2000, help="forecasts timed")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    torch.set_num_threads(1)
    try:
        pred = IntentionPredictor.from_dir(args.weights)
    except FileNotFoundError as e:  # a folder without the models: --weights names the wrong one
        raise cli_args.UsageError(f"--weights: {e}") from None
    m = bench(pred, args.n)
    m["coupling_model_count"] = int(pred.coupling is not None)
    _, _, files = _inputs(1)
    cfg = {"n": args.n, "threads": 1, "history": pred.history, "horizon": pred.horizon}
    wfiles = sorted(str(p) for p in Path(args.weights).glob("*.safetensors"))
    emit(m, run_info(cfg, files=files + wfiles), as_json=args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
