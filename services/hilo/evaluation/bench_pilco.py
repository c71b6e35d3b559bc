"""`hilo bench pilco`: seconds of model training, of one objective+gradient and of a policy optimisation
on the pendulum task (200 transitions, horizon 40, 30 basis functions: the GPflow PILCO reference point,
0.86 s per objective+gradient) and the assist task (150 transitions, horizon 30, 20 basis functions);
optimisers side by side at the same evaluation budget from the same start. By default that budget is
the task's own (`hilo eval pendulum` / `eval assist`: its evaluations and restarts), so that the
policy seconds are those of one real iteration; `--evals N` cuts it to N for a quick comparison.

The objective+gradient is timed three ways, interleaved, medians of `--reps`: the CPU path (moment
matching with its gradient written out, in numpy), the same through torch autograd (`_autograd_s`, the
path CUDA takes; `autograd_to_numpy_ratio`) and the direct implementation (`_reference_s`)."""

from __future__ import annotations

import argparse
import contextlib
import copy
import statistics
import sys
import time

import numpy as np
import torch

from hilo.core import cli_args
from hilo.models.pilco import OptimConfig, Pilco


def _time_objective(agent: Pilco, m0, s0, reps: int) -> dict[str, float]:
    """Median seconds of one objective+gradient for each implementation, interleaved (so that load from
    other processes hits all alike): `numpy` (the CPU path: gradients written out, gp_moments_numpy),
    `autograd` (the same moments through torch autograd, the path CUDA takes) and `reference` (the
    direct implementation: all E x E output pairs, nothing cached)."""
    from hilo.models.pilco.implementation import autograd_implementation, reference_implementation

    if agent.policy is None:
        agent._init_policy()
    m0, s0 = agent._t(m0), agent._t(s0)

    def once() -> float:
        agent.policy.zero_grad()
        t = time.perf_counter()
        agent.objective(m0, s0).backward()
        return time.perf_counter() - t

    times: dict[str, list[float]] = {"numpy": [], "autograd": [], "reference": []}
    contexts = {"numpy": contextlib.nullcontext, "autograd": autograd_implementation,
                "reference": reference_implementation}  # fmt: skip
    for _ in range(reps):
        for name, ctx in contexts.items():
            with ctx():
                times[name].append(once())
    return {name: statistics.median(v) for name, v in times.items()}


def _pendulum_agent(seed: int):
    from hilo.algorithms.pendulum import Pendulum
    from hilo.evaluation.pendulum import PendulumEvalConfig, make_task, run_episode

    cfg = PendulumEvalConfig()
    spec, cost, pc = make_task(cfg, seed)
    env = Pendulum(seed=seed)
    rng = np.random.default_rng(seed)
    eps = [run_episode(env, 40, lambda x: rng.uniform(-2, 2)) for _ in range(5)]
    data = tuple(np.concatenate([e[0][sl] for e in eps]) for sl in (slice(None, -1), slice(1, None)))
    u = np.concatenate([e[1] for e in eps])
    return Pilco(spec, cost, pc), (data[0], u, data[1]), (np.array([np.pi, 0.0]), np.diag([0.0025, 0.0025]))


def _assist_agent(seed: int):
    from hilo.algorithms.assisted_arm import AssistedArmEnv
    from hilo.evaluation.assist import AssistEvalConfig, make_task

    cfg = AssistEvalConfig()
    spec, cost, pc = make_task(cfg, seed)
    env = AssistedArmEnv(seed=seed)
    rng = np.random.default_rng(seed)
    xs, us, xn = [], [], []
    for _ in range(5):
        x = env.reset()
        for _ in range(30):
            u = rng.normal(5, 3)
            x2 = env.step(u)
            xs.append(x)
            us.append(u)
            xn.append(x2)
            x = x2
    return Pilco(spec, cost, pc), (np.array(xs), np.array(us), np.array(xn)), (
        np.array([0, 0, 1.5, 1.5]), np.diag([1e-4, 1e-4, 0.05, 0.05]))  # fmt: skip


def bench_task(name: str, make, evals: int | None, reps: int, methods, seed: int = 0) -> dict:
    """`evals` None: the task's own budget (its PilcoConfig's evaluations)."""
    agent, data, (m0, s0) = make(seed)
    evals = agent.config.optim.max_evals if evals is None else evals
    t = time.perf_counter()
    info = agent.fit_dynamics(*data)
    fit_s = time.perf_counter() - t
    og = _time_objective(agent, m0, s0, reps)
    start = copy.deepcopy(agent.policy.state_dict())
    out = {
        "data_count": info["n"],
        "model_fit_s": fit_s,
        "objective_grad_s": og["numpy"],
        "objective_grad_autograd_s": og["autograd"],
        "objective_grad_reference_s": og["reference"],
        "autograd_to_numpy_ratio": og["autograd"] / og["numpy"],
        "sparse_count": int(info["sparse"]),
    }
    for m in methods:
        agent.policy.load_state_dict(start)
        r = agent.optimize_policy(
            m0, s0, optim=OptimConfig(method=m, max_evals=evals, max_iter=evals, time_limit_s=1e9)
        )
        out[m] = {
            "evals_budget_count": evals,
            "policy_opt_s": r.seconds,
            "final_cost": r.value,
            "initial_cost": r.initial,
            "evals_count": r.n_evals,
        }
    return out


TASKS = ("pendulum", "assist")
METHODS = ("lbfgs", "scipy", "adam")  # OptimConfig.method


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo bench pilco", description=__doc__)
    ap.add_argument(
        "--evals",
        type=cli_args.positive_int,
        default=None,
        help="objective+gradient evaluations per optimiser (default: the task's own, as one iteration runs)",
    )
    ap.add_argument("--reps", type=cli_args.positive_int, default=5)
    ap.add_argument("--tasks", type=cli_args.choice_list(TASKS), default="pendulum,assist")
    ap.add_argument("--methods", type=cli_args.choice_list(METHODS), default="lbfgs,scipy,adam")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    from hilo.core.report import emit, format_table, run_info

    makers = {"pendulum": _pendulum_agent, "assist": _assist_agent}
    methods = a.methods
    metrics, rows = {}, []
    for task in a.tasks:
        print(f"bench {task} ...", file=sys.stderr)
        r = bench_task(task, makers[task], a.evals, a.reps, methods)
        metrics[task] = {k: v for k, v in r.items() if not isinstance(v, dict)}
        for m in methods:
            metrics[task][f"{m}_policy_opt_s"] = r[m]["policy_opt_s"]
            metrics[task][f"{m}_final_cost"] = r[m]["final_cost"]
            rows.append({"task": task, "optimizer": m, **r[m], "objective_grad_s": r["objective_grad_s"],
                         "objective_grad_autograd_s": r["objective_grad_autograd_s"],
                         "objective_grad_reference_s": r["objective_grad_reference_s"],
                         "model_fit_s": r["model_fit_s"], "data_count": r["data_count"]})  # fmt: skip
    emit(
        metrics,
        run_info({"evals": a.evals, "reps": a.reps, "threads": 1}),
        as_json=a.json,
        text=format_table(rows),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
