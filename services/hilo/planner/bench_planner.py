"""`hilo bench planner`: the planner's time per policy_mpc tick (one batched MC-dropout pass of the
policy over N_s sequences of T predicted states, the batched unicycle rollouts and the costs),
p50 / p99, against N_s and the policy's size, on one thread (torch.set_num_threads(1)).

Sizes: the committed default policy, a mid one [512, 256, 256, 128] and the paper's largest
[2048, 1024, 1024, 512] (random weights: the time does not depend on their values). The budget
(DESIGN.md): 10 ms p99 at N_s = 50, T = 10."""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from hilo.algorithms.planner import Planner, PlannerConfig
from hilo.core import cli_args
from hilo.models.policy import PAPER_LAYERS, FollowPolicy

MID_LAYERS = (("fc", 512), ("fc", 256), ("lstm", 256), ("lstm", 128))
BUDGET_MS = 10.0


def time_ticks(
    policy: FollowPolicy,
    n_samples: int,
    horizon: int = 10,
    reps: int = 100,
    seed: int = 0,
    base: PlannerConfig | None = None,
) -> np.ndarray:
    """Tick times (ms) of policy_mpc with the settings of `base` (default: PlannerConfig's)."""
    cfg = dataclasses.replace(
        base or PlannerConfig(), mode="policy_mpc", n_samples=n_samples, horizon=horizon, seed=seed
    )
    planner = Planner(cfg, policy)
    dt = 0.028
    rng = np.random.default_rng(seed)
    out = []
    for i in range(reps + 5):
        # a walking forecast with a little variety from tick to tick, as a real one has
        speed = 0.8 + 0.2 * rng.random()
        heading = 0.3 * rng.standard_normal()
        v = speed * np.array([np.cos(heading), np.sin(heading)])
        states = np.array([[-0.6 + v[0] * dt * (k + 1), v[1] * dt * (k + 1), *v] for k in range(horizon)])
        coupling = np.tile([0.6, 0.0], (horizon, 1))
        t0 = time.perf_counter()
        planner.plan(np.zeros(3), states, coupling, vw=np.array([speed, 0.0]))
        if i >= 5:  # warm-up
            out.append((time.perf_counter() - t0) * 1e3)
    return np.array(out)


def main(argv: list[str] | None = None) -> int:
    from hilo.core.report import emit, format_table, run_info
    from hilo.planner.train_policy import WEIGHTS_DIR, load_policy

    ap = argparse.ArgumentParser(prog="hilo bench planner", description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=cli_args.positive_int, nargs="+", default=[10, 25, 50, 100])
    ap.add_argument(
        "--reps",
        type=cli_args.positive_int,
        default=100,
        help="ticks timed per point (the paper size: a tenth)",
    )
    ap.add_argument(
        "--sizes", nargs="+", default=["default", "mid", "paper"], choices=["default", "mid", "paper"]
    )
    ap.add_argument(
        "--planner-config",
        default=None,
        help="the planner's settings as `hilo planner` reads them (default: the simulated walker's, "
        "deploy/sim/planner.toml); '' for PlannerConfig's defaults",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from hilo.planner.eval_following import DEPLOYED_PLANNER, deployed_planner_config

    path = str(DEPLOYED_PLANNER) if args.planner_config is None else args.planner_config
    base = deployed_planner_config(Path(path)) if path else PlannerConfig()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    policies = {}
    for s in args.sizes:
        if s == "default":
            policies[s] = load_policy(WEIGHTS_DIR)
        else:
            policies[s] = FollowPolicy(MID_LAYERS if s == "mid" else PAPER_LAYERS).eval()
    metrics, rows = {}, []
    for s, pol in policies.items():
        layers = "[" + ", ".join(str(n) for _, n in pol.layer_spec) + "]"
        for n in args.samples:
            reps = max(10, args.reps // 10) if s == "paper" else args.reps
            t = time_ticks(pol, n, reps=reps, base=base)
            p50, p99 = float(np.percentile(t, 50)), float(np.percentile(t, 99))
            metrics[f"{s}_ns{n}"] = {"tick_p50_ms": p50, "tick_p99_ms": p99, "reps_count": len(t)}
            rows.append(
                {"policy": s, "layers": layers, "N_s": n, "p50_ms": p50, "p99_ms": p99, "reps": len(t)}
            )
    text = f"planner tick (policy_mpc, T=10, one thread, settings {path or 'PlannerConfig defaults'}):\n"
    text += format_table(rows)
    if "default" in policies and 50 in args.samples:
        p99 = metrics["default_ns50"]["tick_p99_ms"]
        text += f"\ndefault policy at N_s=50: p99 {p99:.2f} ms against the {BUDGET_MS:.0f} ms budget: "
        text += "within" if p99 <= BUDGET_MS else "OVER"
    cfg = {
        "samples": args.samples,
        "sizes": args.sizes,
        "threads": 1,
        "horizon": 10,
        "planner_config": path,
        "planner": dataclasses.asdict(base),
    }
    emit(
        metrics,
        run_info(config=cfg, files=[WEIGHTS_DIR / "policy.safetensors"]),
        as_json=args.json,
        text=text,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
