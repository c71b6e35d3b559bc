"""`hilo eval assist`: the assist paper's Sec. V experiment in simulation. PILCO learns the assistive
torque u of the one-link arm driven by a simulated subject's EMG (hilo.algorithms.assisted_arm):
15 s of random torque u ~ N(5, 3^2), then 5 iterations of 3 s; cost on E_r, E_l only (T_s = 0).

The paper's T sits in the exponent as a weight (T_s = 0 makes T^-1 undefined): c = 1 - exp(-E^T T E /
(2 sigma_c^2)). sigma_c = 0.04 puts the unassisted subject's cost near 0.5 per step (E^T T E averages
about 0.0024 in an unassisted reach), well inside (0.1, 0.9). The arm error is reported in m of
arc at the 1 m link tip (equal to rad).

Why the %MVC ratio lags the cost ratio (measured, seed 0, 4 episodes per point, hand-made assist
u = a x the subject's intended torque): the cost ranks policies as %MVC does, with its minimum at
a = 1 for every width tried (sigma_c 0.025-0.06), so the width is not what holds %MVC back. At
sigma_c = 0.04: a = 0 gives cost 11.56 / 26.9 %MVC, a = 0.75 2.28 / 9.0, a = 0.9 1.24 / 6.7, a = 1
0.90 / 5.6. The %MVC target (ratio 0.25, ~6.7 %MVC) thus needs a cost ratio of ~0.11, far below the
cost target's 0.5: the floor (onset pre-tension in step 1, rest noise 2.4 %MVC) leaves the ideal
assist at ratio 0.21. What limits the learner is the model and the optimiser's budget (see the
report of `--verbose`: predicted against real cost per iteration)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from hilo.models.pilco import OptimConfig, Pilco, PilcoConfig, SaturatingCost, StateSpec
from hilo.models.pilco.sparse import SparseGPConfig

log = logging.getLogger(__name__)


@dataclass
class AssistEvalConfig:
    random_s: float = 15.0  # paper
    random_mean_nm: float = 5.0  # paper: u ~ N(5, 3^2)
    random_std_nm: float = 3.0
    iterations: int = 5  # paper
    horizon_s: float = 3.0  # paper
    n_basis: int = 20  # paper
    t_v: tuple[float, float] = (0.0005, 0.0001)  # paper's T_v
    cost_width: float = 0.04  # sigma_c, see module docstring
    unassisted_episodes: int = 5  # paper: five trials without assistance
    max_exact: int = 100  # FITC above 100 transitions: E = 4 outputs make exact moment matching O(16 n^2)
    # FITC inducing inputs shared by the 4 outputs. 100 against 50 (final %MVC ratio, full experiment,
    # seeds 0-4): 0.264 / 0.484 / 0.367 / 0.635 / 0.665 against 0.334 / 0.573 / 0.431 / 0.900 / 0.508,
    # better on 4 of 5 (chosen on seeds 0-2; of the two checked after, one better, one worse). 150 on
    # seed 0: 0.469; the exact GP was worse on seeds 0-2 (0.566 / 1.58 / 1.28).
    n_inducing: int = 100
    # up to 2 screened random restarts when the warm start stalls before its budget (PilcoConfig.policy_restarts)
    policy_restarts: int = 2
    # bounded by evaluations alone: a wall-clock limit made the result depend on the machine's load
    # (seed 0, 50 inducing inputs, with 19 s and two other jobs on the 2 cores: ratios 0.358 / 0.502;
    # alone: 0.189 / 0.334)
    # L-BFGS iterations bounded by the evaluations too (as `hilo eval assist` always ran it: max_iter =
    # max_evals; the library's 60 iterations gave seed 0 a fifth-iteration %MVC of 35.6 against 8.9)
    optim: OptimConfig = field(
        default_factory=lambda: OptimConfig(max_iter=OptimConfig.max_evals, time_limit_s=0.0)
    )


def make_task(cfg: AssistEvalConfig, seed: int):
    spec = StateSpec(4)  # theta does not wrap on a reach of pi/2: no sin/cos augmentation
    w = np.diag(cfg.t_v) / cfg.cost_width**2
    cost = SaturatingCost([0.0, 0.0], w, idx=(2, 3))
    steps = int(round(cfg.horizon_s / 0.1))
    pc = PilcoConfig(n_basis=cfg.n_basis, u_max=(10.0,), horizon=steps, max_exact=cfg.max_exact,
                     sparse=SparseGPConfig(n_inducing=cfg.n_inducing), optim=cfg.optim, seed=seed,
                     policy_restarts=cfg.policy_restarts)  # fmt: skip
    return spec, cost, pc


def run(cfg: AssistEvalConfig, seed: int, env_factory=None, progress=None) -> dict:
    if env_factory is None:
        from hilo.algorithms.assisted_arm import AssistedArmEnv

        env_factory = AssistedArmEnv
    env = env_factory(seed=seed)
    dt = env.control_dt
    steps = int(round(cfg.horizon_s / dt))
    spec, cost, pc = make_task(cfg, seed)
    agent = Pilco(spec, cost, pc)
    rng = np.random.default_rng(seed + 1)

    def episode(act):
        x = env.reset()
        xs, us, mvc = [x], [], []
        for _ in range(steps):
            u = float(np.clip(act(x), -10.0, 10.0))
            x = env.step(u)
            xs.append(x)
            us.append(u)
            mvc.append(env.percent_mvc())
        xs = np.array(xs)
        return xs, np.array(us), np.array(mvc), float(cost.value_np(xs[1:]).sum())

    def trace(xs, mvc) -> dict:
        # one episode over time for the plot (Fig. 7): joint angle, and %MVC averaged over both channels
        return {"t_s": (dt * np.arange(1, steps + 1)).tolist(), "theta_rad": xs[1:, 0].tolist(),
                "mvc_pct": mvc.mean(1).tolist()}  # fmt: skip

    un = [episode(lambda x: 0.0) for _ in range(cfg.unassisted_episodes)]
    traces = {"unassisted": trace(un[0][0], un[0][2])}
    un_cost = float(np.mean([e[3] for e in un]))
    un_mvc = float(np.mean([e[2].mean() for e in un]))
    data, interaction = [], 0.0
    while interaction < cfg.random_s - 1e-9:
        xs, us, _, _ = episode(lambda x: rng.normal(cfg.random_mean_nm, cfg.random_std_nm))
        data.append((xs[:-1], us, xs[1:]))
        interaction += steps * dt
    rows = []
    for it in range(1, cfg.iterations + 1):
        X, U, XN = (np.concatenate([d[k] for d in data]) for k in range(3))
        fit = agent.fit_dynamics(X, U, XN)
        x0s = np.array([d[0][0] for d in data])
        m0 = np.array([0.0, 0.0, 1.5, 1.5])  # paper's mu_0
        s0 = np.cov(x0s.T) + 1e-4 * np.eye(4)  # start spread as observed
        res = agent.optimize_policy(m0, s0)
        xs, us, mvc, c = episode(agent.controller().act)
        traces[f"iteration {it}"] = trace(xs, mvc)
        data.append((xs[:-1], us, xs[1:]))
        interaction += steps * dt
        rows.append({"iteration": it, "data_count": fit["n"], "sparse": fit["sparse"], "model_fit_s": fit["seconds"],
                     "policy_opt_s": res.seconds, "evals_count": res.n_evals, "stop": res.reason, "accumulated_cost": c,
                     "predicted_cost": res.value, "mvc_pct": float(mvc.mean()),
                     "final_error_rad": float(abs(xs[-1, 0] - math.pi / 2)), "interaction_s": interaction})  # fmt: skip
        log.info("iteration %d starts: %s", it, agent.last_starts)
        if progress is not None:
            progress.update(1)
    src = getattr(env, "emg_texture_source", "")
    return {"rows": rows, "texture": src, "unassisted_cost": un_cost, "unassisted_mvc_pct": un_mvc, "interaction_s": interaction,
            "traces": traces, "target_rad": math.pi / 2,
            "unassisted_final_error_rad": float(np.mean([abs(e[0][-1, 0] - math.pi / 2) for e in un]))}  # fmt: skip


def plot(result: dict, path: str) -> None:
    """The paper's Figs. 6-7 from a `run` result: accumulated cost and mean %MVC per iteration beside
    the unassisted level, then the joint angle and %MVC over the episode, unassisted and learnt."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    its = [x["iteration"] for x in rows]
    fig, axes = plt.subplots(2, 2, figsize=(9, 6))
    for ax, key, un, label in ((axes[0, 0], "accumulated_cost", result["unassisted_cost"], "accumulated cost"),
                               (axes[0, 1], "mvc_pct", result["unassisted_mvc_pct"], "mean %MVC")):  # fmt: skip
        ax.bar(its, [x[key] for x in rows], color="tab:red", label="PILCO")
        ax.axhline(un, color="tab:green", label="no assistance (mean of the trials)")
        ax.set_xlabel("iteration")
        ax.set_ylabel(label)
        ax.set_xticks(its)
    axes[0, 0].legend(fontsize=8)
    axes[0, 1].axhline(0.25 * result["unassisted_mvc_pct"], color="0.5", ls=":", label="target: 25 % of it")
    axes[0, 1].legend(fontsize=8)
    traces = result["traces"]
    shown = ["unassisted"] + [k for k in traces if k != "unassisted"]
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, max(len(shown) - 1, 1)))
    for i, name in enumerate(shown):
        tr = traces[name]
        style = (
            {"color": "tab:green", "lw": 2} if name == "unassisted" else {"color": colours[i - 1], "lw": 1.2}
        )
        label = "unassisted (first trial)" if name == "unassisted" else name
        axes[1, 0].plot(tr["t_s"], tr["theta_rad"], label=label, **style)
        axes[1, 1].plot(tr["t_s"], tr["mvc_pct"], label=label, **style)
    axes[1, 0].axhline(result["target_rad"], color="0.5", ls=":", label="target")
    axes[1, 0].set_ylabel("joint angle (rad)")
    axes[1, 1].set_ylabel("%MVC (mean of E_r, E_l)")
    for ax in axes[1]:
        ax.set_xlabel("time in the episode (s)")
    axes[1, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo eval assist", description=__doc__)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument(
        "--plot", default=None, help="PNG of cost and %%MVC per iteration and over the episodes (Figs. 6-7)"
    )
    ap.add_argument(
        "--max-evals",
        type=int,
        default=AssistEvalConfig().optim.max_evals,
        help="objective+gradient evaluations per policy search (L-BFGS iterations bounded alike)",
    )
    ap.add_argument(
        "--time-limit",
        type=float,
        default=AssistEvalConfig().optim.time_limit_s,
        help="seconds per policy optimisation (0: none, the default: --max-evals bounds it, so the "
        "result does not depend on the machine's load)",
    )
    ap.add_argument("--restarts", type=int, default=AssistEvalConfig.policy_restarts,
                    help="random policy starts besides the warm start")  # fmt: skip
    ap.add_argument("--compile", action="store_true", help="torch.compile the GP moment matching")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("-v", "--verbose", action="store_true", help="log each policy start")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    if a.verbose:
        for name in ("hilo", __name__):
            logging.getLogger(name).setLevel(logging.INFO)
    torch.set_num_threads(1)
    if a.compile:
        from hilo.models.pilco.moment_matching import enable_compile

        enable_compile()
    optim = dataclasses.replace(AssistEvalConfig().optim, max_evals=a.max_evals, max_iter=a.max_evals,
                                time_limit_s=a.time_limit)  # fmt: skip
    cfg = AssistEvalConfig(iterations=a.iterations, policy_restarts=a.restarts, optim=optim)
    from tqdm import tqdm

    from hilo.core.report import emit, format_table, run_info

    t0 = time.perf_counter()
    with tqdm(total=cfg.iterations, file=sys.stderr, desc="assist") as bar:
        r = run(cfg, a.seed, progress=bar)
    rows = r["rows"]
    costs = [x["accumulated_cost"] for x in rows]
    metrics = {
        "accumulated_cost": costs,
        "unassisted_cost": r["unassisted_cost"],
        "final_to_unassisted_cost_ratio": costs[-1] / r["unassisted_cost"],
        "mvc_pct": [x["mvc_pct"] for x in rows],
        "unassisted_mvc_pct": r["unassisted_mvc_pct"],
        "final_to_unassisted_mvc_ratio": rows[-1]["mvc_pct"] / r["unassisted_mvc_pct"],
        "final_error_m": rows[-1]["final_error_rad"],
        "unassisted_final_error_m": r["unassisted_final_error_rad"],
        "interaction_s": r["interaction_s"],
        "policy_opt_max_s": max(x["policy_opt_s"] for x in rows),
        "model_fit_max_s": max(x["model_fit_s"] for x in rows),
        "wall_s": time.perf_counter() - t0,
    }
    if a.plot:
        plot(r, a.plot)
    text = (
        format_table(rows)
        + "\n\n"
        + format_table([{k: v for k, v in metrics.items() if not isinstance(v, list)}])
    )
    tex = r.get("texture", "")
    files = [tex.split(":", 1)[1]] if tex.startswith("uci:") else []
    emit(
        metrics,
        run_info(asdict(cfg), files=files, seeds=[a.seed], emg_texture=tex),
        as_json=a.json,
        text=text,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
