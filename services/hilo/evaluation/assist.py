"""`hilo eval assist`: the assist paper's Sec. V experiment in simulation. PILCO learns the assistive
torque u of the one-link arm driven by a simulated subject's EMG (hilo.algorithms.assisted_arm):
15 s of random torque u ~ N(5, 3^2), then 5 iterations of 3 s; cost on E_r, E_l only (T_s = 0).

The paper's T sits in the exponent as a weight (T_s = 0 makes T^-1 undefined): c = 1 - exp(-E^T T E /
(2 sigma_c^2)). sigma_c = 0.04 puts the unassisted subject's mean cost per step at 0.37-0.39 (E^T T E
averages about 0.0024 in an unassisted reach): inside (0.1, 0.9) on the mean, but bimodal, not near
0.5. The reach's first 1.2 s, the agonist working hard, cost 0.78 per step on average, the 1.8 s
after it, the arm near the target and the subject relaxing, 0.10; 39-42 % of the unassisted steps
cost under 0.1 and 6-10 % over 0.9 (seeds 0-2, 5 episodes each; seed 0 alone before the EMG texture
was demodulated over 125 samples: 0.385, 41 %, 6 %). So the episode's sum (~11) is mostly the reach,
where the cost still tells a stronger push from a weaker one. The arm error is reported in m of
arc at the 1 m link tip (equal to rad).

Why the %MVC ratio lags the cost ratio (measured, seed 0, 4 episodes per point, hand-made assist
u = a x the subject's intended torque): the cost ranks policies as %MVC does, with its minimum at
a = 1 for every width tried (sigma_c 0.025-0.06), so the width is not what holds %MVC back (and
what the learner makes of it, seeds 0-9 on an Intel Xeon: sigma_c 0.03 ended at a mean %MVC ratio of
0.943, cost ratio 0.661; 0.06 at 0.907, 0.691; 0.04 at 0.481, 0.217, reproduced twice). At
sigma_c = 0.04: a = 0 gives cost 11.56 / 26.9 %MVC, a = 0.75 2.28 / 9.0, a = 0.9 1.24 / 6.7, a = 1
0.90 / 5.6. The %MVC target (ratio 0.25, ~6.7 %MVC) thus needs a cost ratio of ~0.11, far below the
cost target's 0.5: the floor (onset pre-tension in step 1, rest noise 2.4 %MVC) leaves the ideal
assist at ratio 0.21. What limits the learner is the model and the optimiser's budget (see the
report of `--verbose`: predicted against real cost per iteration).

How close to the ideal the %MVC target asks a policy to be (measured, seed 0, 4 episodes per point,
u = the intended torque + d): d = -0.2 / -0.1 / -0.05 / 0 / +0.05 / +0.1 / +0.2 N m gives %MVC ratio
0.335 / 0.251 / 0.220 / 0.211 / 0.212 / 0.251 / 0.344 and cost 2.27 / 1.31 / 1.02 / 0.91 / 0.84 /
0.91 / 1.10 (a gain of 0.9 or 1.1 on the intended torque: 0.240, 0.233). So the target holds only
within about 0.1 N m of the ideal torque on average, against a subject whose reach needs up to
~1.7 N m. And the paper's T_v weighs E_l 5 times less than E_r: the cost's minimum is a slight
over-push (+0.05 N m), it charges an under-push of 0.2 N m twice what it charges the same over-push
(2.27 against 1.10) while %MVC rises alike, and a cost ratio under 0.1 can still miss the %MVC
target. The learnt policies err on that side: their E_l is above their E_r in most iterations
(`mvc_r_pct`, `mvc_l_pct`). That weighting is not what holds the learner back, though: with a
symmetric T_v = diag(0.0003, 0.0003) (an experiment, not the paper's), seeds 0-9 ended at a %MVC
ratio of 0.594 on the mean against 0.481 (Intel Xeon), their errors now on either side.

What one seed's outcome turns on (measured, seed 0, AMD EPYC): the model extrapolates confidently into
torques the random data hardly tried (u ~ N(5, 3^2) is below 0 one time in twenty), and the policy
search finds such a blind spot. Iteration 3 pushed with u = -0.4 to -3 N m; the model predicted the
arm at 1.03 rad (sd 0.06) and E_r at 1.7 (sd 0.7) after 1 s, the subject pushed E_r to 4.5-5.9 and
the arm still fell back to -1.1 rad (-3.8 by the end): real cost 29.2 against a predicted 13.6.
The next iteration's data then hold that region, and iterations 4-5 cost 2.9 and 2.8. Which seeds
stumble into such a region, and when, decides the fifth iteration's figure. The paper reports over
seven sessions, their mean; over 10 seeds here (`--seeds 10`) the mean cost per iteration was
10.9 / 9.9 / 8.6 / 5.7 / 4.1, and 11.1 / 12.1 / 7.3 / 5.3 / 4.0 once the moment matching's rounding
changed (gp_moments_numpy), its second iteration raised by two seeds that stumbled there (seeds 3
and 9: 28.5 and 23.1). Against 11.5 unassisted. The same code on an Intel Xeon: 10.9 / 8.5 / 8.0 /
5.4 / 2.5.

The policy needs the EMG in its input (measured, Intel Xeon, seeds 0-9): the RBF policy on theta and
theta_dot alone (StateSpec.policy_idx = (0, 1)) ended at a mean %MVC ratio of 0.783 and cost ratio
0.491 (6 of 10 <= 0.5; two seeds 2.5-3.7 rad off the target), against 0.481 and 0.217 on the whole
state. Nor is the EMG alone enough: a hand-made myoelectric assist u = g K (E_r - E_l) (seeds 0-1, 4
episodes per point) gives ratio 0.68 / 0.58 / 1.40 / 2.2 at g = 0.5 / 1 / 2 / 4, unstable above
g = 1 through the 0.1 s window and the subject's delay: a gain on the EMG alone does not reach the
target either. Nor does a simpler policy: the linear policy (PilcoConfig.policy = "linear") on the
whole state ended at a mean %MVC ratio of 0.851 and cost ratio 0.491 (seeds 0-9, Intel Xeon).

Where the best seed's learnt torque parts from the ideal (measured, Intel Xeon, seed 0: its fifth
policy replayed 3 times against u* = the subject's intended torque at the true state): 8.4-8.6 %MVC
against 5.4 for u*, mean u - u* = -0.09 N m, rms 0.28 N m. The error sits in two phases: mid-reach
(steps 7-11) it pushes 1.1 -> 0.7 N m where u* rises to 1.45, and the subject's E_r climbs to
13-34 %MVC; at the end (steps 24-29, the arm at rest at the target) it holds -0.45 N m where u* goes
to -0.1, and E_r climbs to 10-20 %MVC against it. Both are states the data cover thinly: the random
torques N(5, 3^2) never hold the arm still at the target, and the subject's adaptation (its expected
assist, co-contraction) is state the GP does not see.

The model, not the search or the policy class, is what falls short (measured, AMD EPYC, seeds 0-2,
the experiment's loop with 3 unassisted episodes, then every model refitted on the 30 s of data):
an RBF policy of the same 20 basis functions fitted by regression to u* (rms 0.05-0.06 N m) reaches
a %MVC ratio of 0.204 / 0.216 / 0.236 (u* itself 0.205 / 0.202 / 0.198), so the class holds the
target. The final FITC model predicts that policy's cost at 3.0 / 12.8 / 4.2 against a real 0.87 /
0.93 / 1.01, and the learnt fifth policy's at 1.7 / 8.2 / 7.6 against a real 6.5 / 9.1 / 7.2: on
seeds 0 and 1 it ranks the learnt policy above the ideal one, and a search started at the ideal
(seed 0) drifted to a policy it predicted at 1.46 whose real cost was 1.61 (%MVC ratio 0.321). The
exact GP on the same data misranks too (seeds 0 and 2; predicted 10.3 and 7.5 for the ideal). Low
EMG all through the reach lies outside every episode so far, the model's variance there is large,
and at a cost minimum on the edge of the data (E >= 0) variance only raises the expected
saturating cost: the search stays on the side it has seen. Predicting E_r, E_l as absolute next
values instead of changes (PILCO's `difi` complement; E has no inertia of its own) was worse on
seeds 0-1 (ratios 1.77 and 2.55): far from the data such a GP reverts to E = 0, the cost's minimum,
and the search went there. Around the data's mean instead (the GP fitted on E' less the mean of E' over the data, so
that far from it the prediction reverts to a typical E; its moments checked against Monte Carlo), seeds
0-14 on the AMD EPYC: mean %MVC ratio 0.699, median 0.571, 10 of 15 cost ratios <= 0.5, against the
default's 0.509 / 0.325 / 12 on the same seeds; and with E_r, E_l out of the GPs' inputs as well (the
next window's E as a function of theta, theta_dot and u alone), seeds 0-7 and 9: 0.953 against 0.554,
four of nine above the unassisted %MVC. Neither kept (2026-12-24). Two more models, seeds 0-4 on the AMD EPYC against the default's 0.608
(cost ratio 0.252) in the same runs, neither kept: the GPs on sqrt(E) (the variance-stabilising
transform for noise that grows with the signal) with the search's cost linear in E (quadratic in
sqrt E, weights matched to the paper's at the unassisted E), mean %MVC ratio 0.922 (cost 0.657); a
linear prior mean under the GPs (least squares on the data, the GPs on its residual; its moments are
exact, checked against Monte Carlo), 1.138 (0.776): its first policies cost 25.7-28.9 against 11.5
unassisted, the linear trend of the random data (u ~ N(5, 3^2)) carried far outside it. What did
help: thinning the random data once policy episodes come in (AssistEvalConfig.random_stride, measured
over 30 seeds there)."""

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


# The targets: final cost and %MVC against the unassisted ones, arm error at the end (rad)
COST_TARGET_RATIO = 0.5
MVC_TARGET_RATIO = 0.25
FINAL_ERROR_TARGET_RAD = 0.1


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
    # seed 0: 0.469; the exact GP was worse on seeds 0-2 (0.566 / 1.58 / 1.28). Those runs were on an
    # earlier machine: the outcome follows floating-point details (see the module docstring), and on an
    # AMD EPYC the same code gave 0.407 / 0.802 / 0.761 / 0.365 / 0.977 for seeds 0-4 (mean of seeds
    # 0-9 0.685, cost ratio 0.357; `--seeds 10`); with the moment matching's gradient written out
    # (gp_moments_numpy: same values to rounding), 0.659 / 0.682 / 0.659 / 0.679 / 0.362 (mean of
    # seeds 0-9 0.713, cost ratio 0.351). The same code on an Intel Xeon: 0.306 / 0.361 / 0.726 / 0.592 /
    # 0.540 for seeds 0-4, mean of seeds 0-9 0.481 (median 0.460), cost ratio 0.217 (10 of 10 <= 0.5).
    # On that Intel Xeon, seeds 0-9: 150 inducing inputs 0.840 (cost ratio 0.567), the exact GP
    # throughout (max_exact 300) 0.923 (0.682). Neither kept. FITC's noise collapses (its E_r, E_l noise
    # sd fits at 0.005-0.02, against one-step errors of 0.14-0.86; the exact GP fits 0.1-0.75): a floor of
    # 0.05 / 0.15 x the targets' std (SparseGPConfig.noise_floor_rel, 1e-3 here) gave a mean %MVC ratio
    # of 0.576 / 0.601 on seeds 0-4 and 0.958 / 0.930 on seeds 5-9, against 0.659 and 0.582 (AMD EPYC).
    # Not kept. With random_stride 5 (below), the exact GP throughout (max_exact 300), seeds 0-14 on the AMD
    # EPYC: mean / median %MVC ratio 0.701 / 0.481, cost ratio <= 0.5 on 9 (0.509 / 0.325, 12 as it
    # stands; better on 7 of 15, two seeds at the %MVC target against one). Not kept (2026-12-24). Five
    # hyperparameter starts per GP fit instead of two (GPTrainConfig and SparseGPConfig restarts), the
    # same seeds: 0.593 / 0.432, 12, one seed at the target, better on 7 of 15. Not kept either.
    n_inducing: int = 100
    # up to 2 screened random restarts when the warm start stalls before its budget (PilcoConfig.policy_restarts).
    # Tried on the AMD EPYC, seeds 0-4, final %MVC ratio: probing the warm start and both random ones for
    # 20 evaluations each, the best going on, 0.534 / 1.237 / 0.390 / 0.513 / 0.774 (mean 0.690 against
    # 0.662 as it stands); probes of 30 within 180 evaluations in all, 0.537 / 0.800 / 0.625 / 1.132 /
    # 0.250 (0.669). Neither is better; not kept. Screening 32 random draws per start instead of
    # PilcoConfig's 8 (as `hilo eval pendulum` does), seeds 0-9 on an Intel Xeon: %MVC ratio mean
    # 0.699, cost ratio 0.407 (6 of 10 <= 0.5), against 0.481 and 0.217 (10 of 10). Not kept. No
    # restarts (the warm start alone), seeds 0-9 on the Intel Xeon: 0.596, cost ratio 0.353 (8 of 10).
    policy_restarts: int = 2
    # PILCO's exploration term b in the search's J = sum_t E[c_t] + b sd[c_t] (PilcoConfig.exploration),
    # against the model's reluctance to leave the data (module docstring). Measured on the AMD EPYC,
    # final %MVC ratio mean / cost ratio mean, seeds 0-4 then 5-9: b = 0 0.659 / 0.353, 0.582 / 0.355;
    # -0.1 0.525 / 0.267, 0.930 / 0.746; -0.2 0.469 / 0.284, 0.566 / 0.307 (cost target 10 of 10 seeds
    # against 8); -0.3 0.761 / 0.476; -0.5 0.824 / 0.589 (seeds 0-4). Not monotone in b, and -0.1 turns
    # from second best to worst on the second five seeds: the differences are within the seed-to-seed
    # spread of ten seeds, so b stays 0. Cautious instead, b = +0.2 (seeds 0-14, AMD EPYC, 2026-12-24):
    # mean / median %MVC ratio 0.594 / 0.347, cost ratio <= 0.5 on 12, %MVC ratio <= 0.25 on 2, against
    # 0.509 / 0.325, 12, 1 at b = 0: no fewer seeds lose the model's way (seeds 1 and 10 at 1.46, 2.15).
    exploration: float = 0.0
    # From the second iteration on, the model keeps every random_stride-th transition of the random
    # episodes (1: all of them) beside every policy episode: the random torques (mean 5 N m against
    # the 0-1.7 N m an assisting policy gives) hold the arm where no assisting policy goes, and with
    # all 150 of them the model misjudged the region the search works in. Measured (2026-12-24, one
    # run per seed, the same seeds side by side), final %MVC ratio mean / median, cost ratio <= 0.5,
    # %MVC ratio <= 0.25, seeds 0-14: all (1) 0.714 / 0.549, 11, 0; every 5th 0.509 / 0.325, 12, 1;
    # the first 90 / 60 / 30 / none of them 0.547 / 0.500, 14, 0; 0.613 / 0.520, 12, 1; 0.612 /
    # 0.265, 12, 5; 0.703 / 0.388, 11, 2 (fewer: better typical seeds, more that lose the model's way).
    # Every 5th, chosen on those seeds, then on seeds 15-29: 0.763 / 0.629, 10, 0 against all's 0.930 /
    # 0.756, 6, 0, better on 10 of 15 (over the 30 seeds: mean 0.636 against 0.822). Still far from
    # the 0.25 target: the fewer random transitions, the more seeds stray where the model has no data.
    # Keeping instead the 30 random transitions nearest the policy episodes' (scaled distance in
    # (x, u)), seeds 0-14 against every 5th side by side: 0.664 / 0.503, 12, 2 (better on 4 of 15).
    # Warm-starting each search from the policy with the lowest real cost so far instead of the last
    # one (the previous one's real cost is known by then): 0.500 / 0.283, 12, 3 (better on 8 of 15,
    # equal where the last was the best; seeds 2 and 14 drifted from their best to 6.1 and 5.1).
    # Neither kept (2026-12-24, AMD EPYC).
    # Two state layouts, measured against this one on seeds 0-14 (AMD EPYC, 2026-12-24; mean / median
    # %MVC ratio, cost ratio <= 0.5, %MVC ratio <= 0.25; as it stands 0.509 / 0.325, 12, 1), neither
    # kept: the previous torque in the state as a GP input (not the policy's; its moments carried
    # exactly through each step, checked against Monte Carlo): the subject feels the robot's push within
    # ~40 ms, so a window's EMG still answers part of the previous torque, and on held-out near-ideal
    # assist episodes it cut the GPs' one-step E_r error by a fifth (0.44 / 0.38 / 0.29 -> 0.35 / 0.30 /
    # 0.24, seeds 0-2); the learnt assist, 0.588 / 0.498, 11, 1 (better on 6 of 15). The EMG as net
    # and sum (E_r - E_l, E_r + E_l; the net command is nearly linear in the torque, the cost rotated
    # to match), seeds 0-3 and 8-11: 1.001 against 0.598 on those seeds (better on 3 of 8).
    random_stride: int = 5
    # bounded by evaluations alone: a wall-clock limit made the result depend on the machine's load
    # (seed 0, 50 inducing inputs, with 19 s and two other jobs on the 2 cores: ratios 0.358 / 0.502;
    # alone: 0.189 / 0.334)
    # L-BFGS iterations bounded by the evaluations too (as `hilo eval assist` always ran it: max_iter =
    # max_evals; the library's 60 iterations gave seed 0 a fifth-iteration %MVC of 35.6 against 8.9).
    # Twice the evaluations (240, `--max-evals 240`, seeds 0-9): final %MVC ratio mean 0.902 against
    # 0.713, cost ratio 0.711 against 0.351 (5 of 10 <= 0.5 against 8); seeds 0 and 3 came closer to the
    # target (0.32, 0.30) but seeds 6 and 9 ended at a cost of 20.7 (the longer search went further into
    # the model's blind spots). Not kept. Half (60 evaluations and iterations, seeds 0-9, Intel Xeon):
    # mean 0.775, cost ratio 0.554 (5 of 10 <= 0.5), against 0.481 and 0.217 on the same machine.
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
                     policy_restarts=cfg.policy_restarts, exploration=cfg.exploration)  # fmt: skip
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
    un_mvc_rl = np.mean([e[2].mean(0) for e in un], axis=0)  # per channel: E_r (agonist), E_l
    data, interaction = [], 0.0
    while interaction < cfg.random_s - 1e-9:
        xs, us, _, _ = episode(lambda x: rng.normal(cfg.random_mean_nm, cfg.random_std_nm))
        data.append((xs[:-1], us, xs[1:]))
        interaction += steps * dt
    rows = []
    n_random = len(data)  # the random episodes come first
    for it in range(1, cfg.iterations + 1):
        model_data = data
        if it > 1 and cfg.random_stride > 1:  # see AssistEvalConfig.random_stride
            thin = [tuple(a[:: cfg.random_stride] for a in d) for d in data[:n_random]]
            model_data = thin + data[n_random:]
        X, U, XN = (np.concatenate([d[k] for d in model_data]) for k in range(3))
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
                     "predicted_cost": agent.predicted_cost(m0, s0, res), "mvc_pct": float(mvc.mean()),
                     "mvc_r_pct": float(mvc[:, 0].mean()), "mvc_l_pct": float(mvc[:, 1].mean()),
                     "final_error_rad": float(abs(xs[-1, 0] - math.pi / 2)), "interaction_s": interaction})  # fmt: skip
        log.info("iteration %d starts: %s", it, agent.last_starts)
        if progress is not None:
            progress.update(1)
    src = getattr(env, "emg_texture_source", "")
    return {"seed": seed, "rows": rows, "texture": src, "unassisted_cost": un_cost, "unassisted_mvc_pct": un_mvc,
            "unassisted_mvc_r_pct": float(un_mvc_rl[0]), "unassisted_mvc_l_pct": float(un_mvc_rl[1]), "interaction_s": interaction,
            "traces": traces, "target_rad": math.pi / 2,
            "unassisted_final_error_rad": float(np.mean([abs(e[0][-1, 0] - math.pi / 2) for e in un])),
            "unassisted_final_errors_rad": [float(abs(e[0][-1, 0] - math.pi / 2)) for e in un]}  # fmt: skip


def plot(results: dict | list[dict], path: str) -> None:
    """The paper's Figs. 6-7 from `run` results (one seed, or several): accumulated cost and mean %MVC
    per iteration beside the unassisted level (over several seeds: their means as bars, each seed as a
    dot), then the joint angle and %MVC over the episode, unassisted and learnt (the first seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = [results] if isinstance(results, dict) else list(results)
    result = results[0]
    its = [x["iteration"] for x in result["rows"]]
    fig, axes = plt.subplots(2, 2, figsize=(9, 6))
    many = len(results) > 1
    for ax, key, un_key, label in ((axes[0, 0], "accumulated_cost", "unassisted_cost", "accumulated cost"),
                                   (axes[0, 1], "mvc_pct", "unassisted_mvc_pct", "mean %MVC")):  # fmt: skip
        per = np.array([[x[key] for x in r["rows"]] for r in results])
        ax.bar(
            its,
            per.mean(0),
            color="tab:red",
            label=f"PILCO (mean of {len(results)} seeds)" if many else "PILCO",
        )
        if many:
            for row in per:
                ax.plot(its, row, ".", color="k", ms=4)
        un = float(np.mean([r[un_key] for r in results]))
        ax.axhline(un, color="tab:green", label="no assistance (mean of the trials)")
        ax.set_xlabel("iteration")
        ax.set_ylabel(label)
        ax.set_xticks(its)
        ax.set_ylim(0.0, 1.35 * max(float(per.max()), un))  # room for the legend above the bars and dots
        if key == "mvc_pct":
            ax.axhline(
                MVC_TARGET_RATIO * un,
                color="0.5",
                ls=":",
                label=f"target: {100 * MVC_TARGET_RATIO:.0f} % of it",
            )
        ax.legend(fontsize=8)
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
    if many:
        for ax in axes[1]:
            ax.set_title(f"seed {result['seed']}", fontsize=9)
    axes[1, 1].set_ylabel("%MVC (mean of E_r, E_l)")
    for ax in axes[1]:
        ax.set_xlabel("time in the episode (s)")
    axes[1, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def seed_metrics(r: dict) -> dict:
    """One seed's figures from a `run` result (metric names end in their units). The target "the
    accumulated cost falls over the iterations" as two figures: ``cost_rises_count``, the iterations
    whose cost is above the one before (0: it fell every time), and ``last_to_first_cost_ratio``
    (below 1: the last iteration cost less than the first)."""
    rows = r["rows"]
    costs = [x["accumulated_cost"] for x in rows]
    un_errors = r.get("unassisted_final_errors_rad", [r["unassisted_final_error_rad"]])
    return {
        "accumulated_cost": costs,
        "unassisted_cost": r["unassisted_cost"],
        "final_to_unassisted_cost_ratio": costs[-1] / r["unassisted_cost"],
        "cost_rises_count": sum(b > a for a, b in zip(costs[:-1], costs[1:], strict=True)),
        "last_to_first_cost_ratio": costs[-1] / costs[0],
        "mvc_pct": [x["mvc_pct"] for x in rows],
        "unassisted_mvc_pct": r["unassisted_mvc_pct"],
        "final_to_unassisted_mvc_ratio": rows[-1]["mvc_pct"] / r["unassisted_mvc_pct"],
        # per channel: a policy that pushes harder than the subject needs shifts effort from E_r to
        # the antagonist E_l, which the paper's T_v weighs 5 times less than E_r
        "mvc_r_pct": [x["mvc_r_pct"] for x in rows],
        "mvc_l_pct": [x["mvc_l_pct"] for x in rows],
        "unassisted_mvc_r_pct": r["unassisted_mvc_r_pct"],
        "unassisted_mvc_l_pct": r["unassisted_mvc_l_pct"],
        "final_error_m": rows[-1]["final_error_rad"],
        "unassisted_final_error_m": r["unassisted_final_error_rad"],  # the mean over the trials
        "unassisted_final_error_per_trial_m": list(un_errors),
        "unassisted_final_error_worst_m": float(max(un_errors)),
        "interaction_s": r["interaction_s"],
        "policy_opt_max_s": max(x["policy_opt_s"] for x in rows),
        "model_fit_max_s": max(x["model_fit_s"] for x in rows),
    }


def pooled_metrics(per_seed: list[dict]) -> dict:
    """Several seeds (the paper's seven sessions): means of each figure over the seeds (per iteration
    for the series, as the paper's Fig. 6 shows them), the spread of the final ratios, and on how many
    seeds each target holds. The outcome of one seed turns on small differences (a policy search that
    lands in another basin), so one seed's figure says little on its own.

    The counts, over the seeds: ``cost_target_met_count`` (final cost at most half the unassisted),
    ``mvc_target_met_count`` (final %MVC at most a quarter of it), ``cost_fell_every_iteration_count``
    (no iteration above the one before), ``cost_last_below_first_count``, ``final_error_target_met_count``
    (the last, assisted, episode ends within 0.1 rad of the target) and
    ``unassisted_final_error_target_met_count`` (every unassisted trial does)."""
    out: dict = {"seeds_count": len(per_seed)}
    for k, v in per_seed[0].items():
        vals = [p[k] for p in per_seed]
        if k == "unassisted_final_error_per_trial_m":
            continue  # per seed only (per_seed); pooled as unassisted_final_error_worst_m
        if k.endswith(("_max_s", "_worst_m")):
            out[k] = float(np.max(vals))
        elif isinstance(v, list):
            out[k] = np.mean(vals, axis=0).tolist()
        else:
            out[k] = float(np.mean(vals))
    for k in ("final_to_unassisted_cost_ratio", "final_to_unassisted_mvc_ratio"):
        vals = [p[k] for p in per_seed]
        out[k.replace("_ratio", "_median_ratio")] = float(np.median(vals))
        out[k.replace("_ratio", "_worst_ratio")] = float(np.max(vals))
    out["cost_target_met_count"] = sum(
        p["final_to_unassisted_cost_ratio"] <= COST_TARGET_RATIO for p in per_seed
    )
    out["mvc_target_met_count"] = sum(
        p["final_to_unassisted_mvc_ratio"] <= MVC_TARGET_RATIO for p in per_seed
    )
    out["cost_fell_every_iteration_count"] = sum(p["cost_rises_count"] == 0 for p in per_seed)
    out["cost_last_below_first_count"] = sum(p["last_to_first_cost_ratio"] < 1.0 for p in per_seed)
    out["final_error_target_met_count"] = sum(p["final_error_m"] <= FINAL_ERROR_TARGET_RAD for p in per_seed)
    out["unassisted_final_error_target_met_count"] = sum(
        p["unassisted_final_error_worst_m"] <= FINAL_ERROR_TARGET_RAD for p in per_seed
    )
    return out


# what each count of pooled_metrics counts, printed under the table
COUNT_NOTES = {
    "cost_target_met_count": f"seeds whose last iteration's cost is at most {COST_TARGET_RATIO} x the unassisted",
    "mvc_target_met_count": f"seeds whose last iteration's %MVC is at most {MVC_TARGET_RATIO} x the unassisted",
    "cost_fell_every_iteration_count": "seeds whose cost fell at every iteration (cost_rises_count 0)",
    "cost_last_below_first_count": "seeds whose last iteration cost less than their first",
    "final_error_target_met_count": f"seeds whose last (assisted) episode ends within {FINAL_ERROR_TARGET_RAD} rad "
    "of the target",
    "unassisted_final_error_target_met_count": f"seeds whose every unassisted trial ends within "
    f"{FINAL_ERROR_TARGET_RAD} rad",
}


def _set_up_process(verbose: bool, compile_gp: bool) -> None:
    """Logging, one torch thread and the optional compile: in the main process and in each spawned
    worker alike (a spawned process starts with Python's and torch's defaults)."""
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    if verbose:
        for name in ("hilo", __name__):
            logging.getLogger(name).setLevel(logging.INFO)
    torch.set_num_threads(1)
    if compile_gp:
        from hilo.models.pilco.moment_matching import enable_compile

        enable_compile()


def _run_in_worker(cfg: AssistEvalConfig, seed: int, compile_gp: bool, verbose: bool) -> dict:
    _set_up_process(verbose, compile_gp)
    return run(cfg, seed)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo eval assist", description=__doc__)
    ap.add_argument("--seed", type=int, default=0, help="the (first) seed")
    ap.add_argument("--seeds", type=int, default=1,
                    help="run this many seeds from --seed on and report their means (the paper: 7 sessions)")  # fmt: skip
    ap.add_argument("--jobs", type=int, default=1, help="seeds run at once, one process and one thread each")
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
    ap.add_argument("--exploration", type=float, default=AssistEvalConfig.exploration,
                    help="b in the policy search's J = sum E[c] + b sd[c] (< 0 explores)")  # fmt: skip
    ap.add_argument("--compile", action="store_true", help="torch.compile the GP moment matching")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("-v", "--verbose", action="store_true", help="log each policy start")
    a = ap.parse_args(argv)
    if a.seeds < 1 or a.jobs < 1:
        ap.error("--seeds and --jobs must be at least 1")
    _set_up_process(a.verbose, a.compile)
    optim = dataclasses.replace(AssistEvalConfig().optim, max_evals=a.max_evals, max_iter=a.max_evals,
                                time_limit_s=a.time_limit)  # fmt: skip
    cfg = AssistEvalConfig(iterations=a.iterations, policy_restarts=a.restarts, optim=optim,
                           exploration=a.exploration)  # fmt: skip
    from tqdm import tqdm

    from hilo.core.report import emit, format_table, run_info

    seeds = list(range(a.seed, a.seed + a.seeds))
    t0 = time.perf_counter()
    with tqdm(total=len(seeds) * cfg.iterations, file=sys.stderr, desc="assist") as bar:
        if a.jobs == 1 or len(seeds) == 1:
            results = [run(cfg, s, progress=bar) for s in seeds]
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            # spawn: a forked child would inherit this process's torch and logging state
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(min(a.jobs, len(seeds)), mp_context=ctx) as ex:
                futures = [ex.submit(_run_in_worker, cfg, s, a.compile, a.verbose) for s in seeds]
                results = []
                for f in futures:  # in seed order; the bar moves a seed at a time
                    results.append(f.result())
                    bar.update(cfg.iterations)
    per_seed = [seed_metrics(r) for r in results]
    if len(seeds) == 1:
        metrics = per_seed[0]
    else:
        metrics = pooled_metrics(per_seed)
        metrics.update({f"per_seed/seed{s}": p for s, p in zip(seeds, per_seed, strict=True)})
    metrics["wall_s"] = time.perf_counter() - t0
    if a.plot:
        plot(results, a.plot)
    text = []
    for s, r in zip(seeds, results, strict=True):
        if len(seeds) > 1:
            text.append(f"seed {s}")
        text.append(format_table(r["rows"]))
    scalars = {k: v for k, v in metrics.items() if not isinstance(v, (list, dict))}
    if len(seeds) == 1:
        text.append(format_table([scalars]))
        p = per_seed[0]
        text.append(
            "unassisted final error per trial (m): "
            + " ".join(f"{e:.3f}" for e in p["unassisted_final_error_per_trial_m"])
            + f"\ncost rises at {p['cost_rises_count']} of {len(p['accumulated_cost']) - 1} iterations; "
            f"last / first cost {p['last_to_first_cost_ratio']:.3f}"
        )
    else:
        # one line per seed, then the pooled figures one per line: too many for one row
        text.append(format_table([
            {"seed": s, "cost_per_iteration": " ".join(f"{c:.2f}" for c in p["accumulated_cost"]),
             "mvc_pct_per_iteration": " ".join(f"{x:.1f}" for x in p["mvc_pct"]),
             "final_cost_ratio": p["final_to_unassisted_cost_ratio"],
             "final_mvc_ratio": p["final_to_unassisted_mvc_ratio"],
             "final_mvc_r_l_pct": f"{p['mvc_r_pct'][-1]:.1f} / {p['mvc_l_pct'][-1]:.1f}",
             "cost_rises_count": p["cost_rises_count"],
             "last_to_first_cost_ratio": p["last_to_first_cost_ratio"],
             "final_error_m": p["final_error_m"],
             "unassisted_final_error_per_trial_m": " ".join(f"{e:.3f}" for e in p["unassisted_final_error_per_trial_m"])}
            for s, p in zip(seeds, per_seed, strict=True)
        ]))  # fmt: skip
        text.append(format_table([{"pooled over the seeds": k, "value": v} for k, v in scalars.items()]))
        text.append("\n".join(f"{k}: {note}" for k, note in COUNT_NOTES.items()))
    tex = results[0].get("texture", "")
    files = [tex.split(":", 1)[1]] if tex.startswith("uci:") else []
    emit(
        metrics,
        run_info(asdict(cfg), files=files, seeds=seeds, emg_texture=tex),
        as_json=a.json,
        text="\n\n".join(text),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
