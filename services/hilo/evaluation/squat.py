"""`hilo eval squat`: the assist paper's Sec. IV squat-trajectory tracking with PILCO (offline
simulation, hilo.algorithms.squat_arm): 4 s exploration, then N iterations of a 4 s horizon, 100 basis
functions, the FITC GP once the data outgrow the exact GP; accumulated cost per iteration (Fig. 3)."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from hilo.algorithms.squat_arm import SquatArm, SquatConfig, desired
from hilo.core import cli_args
from hilo.models.pilco import OptimConfig, Pilco, PilcoConfig, SaturatingCost, StateSpec
from hilo.models.pilco.sparse import SparseGPConfig


@dataclass
class SquatEvalConfig:
    iterations: int = 20  # paper
    horizon_s: float = 4.0  # paper
    n_basis: int = 100  # paper
    cost_width: float = 0.25  # sigma_c (rad); T_s = I, T_v = 0 (paper)
    max_exact: int = 200  # E = 5 outputs: exact moment matching costs O(25 n^2) per step
    n_inducing: int = 100
    explore_std: float = 1.0  # random torque spread (N m) of the 4 s exploration
    # bounded by L-BFGS iterations and evaluations alone (every search of a 20-iteration run stopped at
    # the 60 iterations, in 11-21 s on a loaded machine): the 30 s wall-clock limit it had would make
    # the result depend on the machine's load, as it did for `hilo eval assist`
    optim: OptimConfig = field(default_factory=lambda: OptimConfig(time_limit_s=0.0))


def run(cfg: SquatEvalConfig, seed: int = 0, progress=None) -> dict:
    env = SquatArm(seed=seed)
    steps = int(round(cfg.horizon_s / env.control_dt))
    tgt = desired(SquatConfig(), env.control_dt * np.arange(1, steps + 1))
    full_tgt = np.concatenate([tgt, np.zeros((steps, 3))], 1)  # T_s on angles and rates, rates' target 0
    w = np.diag([1.0, 1.0, 1.0, 1.0]) / cfg.cost_width**2
    cost = SaturatingCost(full_tgt[:, :4], w, idx=(0, 1, 2, 3))
    spec = StateSpec(5)
    pc = PilcoConfig(n_basis=cfg.n_basis, u_max=(3.0, 3.0), horizon=steps, max_exact=cfg.max_exact,
                     sparse=SparseGPConfig(n_inducing=cfg.n_inducing), optim=cfg.optim, seed=seed)  # fmt: skip
    agent = Pilco(spec, cost, pc)
    rng = np.random.default_rng(seed + 1)

    def episode(act):
        x = env.reset()
        xs, us = [x], []
        for _ in range(steps):
            u = np.clip(np.asarray(act(x), dtype=np.float64).reshape(2), -3, 3)
            x = env.step(u)
            xs.append(x)
            us.append(u)
        xs = np.array(xs)
        return xs, np.array(us), float(cost.value_np(xs[1:]).sum())

    xs, us, c0 = episode(lambda x: rng.normal(0, cfg.explore_std, 2))
    data = [(xs[:-1], us, xs[1:])]
    m0 = np.array([0.6, -1.2, 0.0, 0.0, 0.0])
    s0 = np.diag([1e-4] * 5)
    rows = [{"iteration": 0, "accumulated_cost": c0, "data_count": 0, "model_fit_s": 0.0, "policy_opt_s": 0.0,
             "predicted_cost": float("nan"), "sparse": False}]  # fmt: skip
    for it in range(1, cfg.iterations + 1):
        X, U, XN = (np.concatenate([d[k] for d in data]) for k in range(3))
        fit = agent.fit_dynamics(X, U, XN)
        res = agent.optimize_policy(m0, s0)
        ctrl = agent.controller()
        xs, us, c = episode(ctrl)
        data.append((xs[:-1], us, xs[1:]))
        rows.append({"iteration": it, "accumulated_cost": c, "data_count": fit["n"], "model_fit_s": fit["seconds"],
                     "policy_opt_s": res.seconds, "predicted_cost": res.value, "sparse": fit["sparse"]})  # fmt: skip
        if progress is not None:
            progress.update(1)
    return {"rows": rows, "n_params": sum(p.numel() for p in agent.policy.parameters())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo eval squat", description=__doc__)
    ap.add_argument(
        "--iterations", type=cli_args.positive_int, default=20, help="fewer than the paper's 20 to save time"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plot", default=None, help="PNG of the accumulated cost per iteration (Fig. 3)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    torch.set_num_threads(1)
    cfg = SquatEvalConfig(iterations=a.iterations)
    from tqdm import tqdm

    from hilo.core.report import emit, format_table, run_info

    t0 = time.perf_counter()
    with tqdm(total=cfg.iterations, file=sys.stderr, desc="squat") as bar:
        r = run(cfg, a.seed, bar)
    rows = r["rows"]
    costs = [x["accumulated_cost"] for x in rows]
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3))
        ax.plot(range(len(costs)), costs, "o-")
        ax.set_xlabel("iteration (0: exploration)")
        ax.set_ylabel("accumulated cost")
        fig.tight_layout()
        fig.savefig(a.plot, dpi=120)
    metrics = {"accumulated_cost": costs, "policy_params_count": r["n_params"],
               "policy_opt_max_s": max(x["policy_opt_s"] for x in rows), "wall_s": time.perf_counter() - t0}  # fmt: skip
    emit(metrics, run_info(asdict(cfg), seeds=[a.seed]), as_json=a.json, text=format_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
