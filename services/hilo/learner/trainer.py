"""The learner's work without the bus: the joint's transitions in, PILCO's next policy out.

:class:`TransitionBuffer` keeps the transitions (x, u, x') the assist published, after a
plausibility check: finite, in range, and kinematically consistent (the angle moved by about
the mean of the two velocities times the control period). The one transition per episode that
spans the simulator's reset (the arm put back at 0) fails that check and is dropped, as is any
transition across a lost sample. :class:`AssistTrainer` runs PILCO (hilo.models.pilco): fit the GP
dynamics on all kept transitions, optimise the RBF policy from the paper's x_0 ~ N(mu_0, S_0) on
the paper's cost (EMG only: T_s = 0), and hands out the policy tensors with its predicted cost."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


@dataclass
class BufferConfig:
    control_dt_s: float = 0.1  # the paper's control period
    #: |theta' - theta - dt (thd + thd') / 2| above this is no physical step (a reset, a lost sample).
    #: The trapezoid's error within one 0.1 s step stays under ~0.05 rad at the accelerations here.
    max_kinematic_error_rad: float = 0.2
    #: Plausibility only: the paper's arm has no joint limits, so exploration may swing it round
    #: several turns (theta is not wrapped); E above 50 (10 x MVC) is no muscle.
    max_abs_state: tuple[float, float, float, float] = (100.0, 50.0, 50.0, 50.0)
    #: Keep the newest this many (10 episodes): the live joint keeps producing 10 transitions a
    #: second while PILCO trains. (Measured when the learner ran the exact GP up to 400 transitions:
    #: 150 transitions, 53 s per iteration on 2 shared cores; it now switches to FITC above
    #: TrainerConfig.max_exact.)
    capacity: int = 300


class TransitionBuffer:
    def __init__(self, cfg: BufferConfig | None = None):
        self.cfg = cfg or BufferConfig()
        self.x: list[np.ndarray] = []
        self.u: list[float] = []
        self.x1: list[np.ndarray] = []
        self.rejected: dict[str, int] = {}
        self.total = 0  # accepted, ever

    def __len__(self) -> int:
        return len(self.x)

    def _reject(self, why: str) -> bool:
        self.rejected[why] = self.rejected.get(why, 0) + 1
        return False

    def add(self, x, u, x1) -> bool:
        x, x1 = np.asarray(x, dtype=float).reshape(-1), np.asarray(x1, dtype=float).reshape(-1)
        u_arr = np.asarray(u, dtype=float).reshape(-1)
        if x.shape != (4,) or x1.shape != (4,) or u_arr.shape != (1,):
            return self._reject("shape")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(x1)) and np.isfinite(u_arr[0])):
            return self._reject("non_finite")
        lim = np.asarray(self.cfg.max_abs_state)
        if np.any(np.abs(x) > lim) or np.any(np.abs(x1) > lim):
            return self._reject("out_of_range")
        err = x1[0] - x[0] - self.cfg.control_dt_s * 0.5 * (x[1] + x1[1])
        if abs(err) > self.cfg.max_kinematic_error_rad:
            return self._reject("not_a_step")
        self.x.append(x)
        self.u.append(float(u_arr[0]))
        self.x1.append(x1)
        self.total += 1
        if len(self.x) > self.cfg.capacity:
            del self.x[0], self.u[0], self.x1[0]
        return True

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array(self.x), np.array(self.u)[:, None], np.array(self.x1)


@dataclass
class TrainerConfig:
    n_basis: int = 20  # paper: 20 basis functions
    u_max_nm: float = 10.0  # paper
    horizon: int = 30  # paper: 3.0 s at 0.1 s
    mu0: tuple[float, float, float, float] = (0.0, 0.0, 1.5, 1.5)  # paper
    #: S_0: the start's spread (arm at rest, the subject's onset co-contraction varies a little).
    #: The one setting that differs from `hilo eval assist`, which takes the covariance of its
    #: episodes' observed starts (+ 1e-4): the live stream does not mark where episodes start. On
    #: seeds 0 and 1, 30 starts each, the E variances are 0.060 / 0.055 and 0.096 / 0.100 since the
    #: EMG texture keeps the real recordings' window-to-window spread (0.01-0.058 before it did).
    s0_diag: tuple[float, float, float, float] = (1e-4, 1e-4, 0.08, 0.08)
    # The other settings of the task are those `hilo eval assist` evaluates (hilo.evaluation.assist.
    # make_task; a test holds the two together), so that its figures describe what this learner does.
    #: The paper's T_v on (E_r, E_l), in the exponent over sigma_c^2 = cost_width^2 (see eval assist).
    t_v: tuple[float, float] = (0.0005, 0.0001)
    cost_width: float = 0.04
    max_evals: int = 120  # policy-search evaluations per iteration (L-BFGS iterations bounded alike)
    #: A live bound besides the evaluations, which the offline eval does without: alone, a search of
    #: 120 evaluations takes 12-13 s here; on a loaded robot computer this stops it in good time.
    time_limit_s: float = 30.0
    policy_restarts: int = 2  # screened random restarts when a start stalls (PilcoConfig)
    exploration: float = 0.0  # b in the search's J = sum E[c] + b sd[c] (PilcoConfig.exploration)
    max_exact: int = 100  # FITC above this many transitions, with n_inducing shared inducing inputs
    n_inducing: int = 100
    gp_restarts: int = 2
    gp_max_iter: int = 80  # L-BFGS iterations per GP restart
    #: Torch threads of the learner: it shares the robot's CPU with the control loop.
    torch_threads: int = 1
    seed: int = 0
    device: str = "auto"  # CUDA when present


@dataclass
class TrainResult:
    tensors: dict
    predicted_cost: float  # J = sum_t E[c(x_t)] predicted for the new policy
    initial_cost: float  # J of the starting policy on the same model
    metrics: dict = field(default_factory=dict)


class AssistTrainer:
    """One PILCO agent across iterations: the policy is warm-started from the previous one."""

    def __init__(self, cfg: TrainerConfig | None = None):
        import torch

        from hilo.models.pilco import OptimConfig, Pilco, PilcoConfig, SaturatingCost, StateSpec
        from hilo.models.pilco.kernels import GPTrainConfig
        from hilo.models.pilco.sparse import SparseGPConfig

        self.cfg = c = cfg or TrainerConfig()
        if c.torch_threads > 0:
            torch.set_num_threads(c.torch_threads)
        spec = StateSpec(state_dim=4)  # theta is not wrapped: a reach within (-pi, pi)
        weight = np.diag(c.t_v) / c.cost_width**2
        cost = SaturatingCost(target=[0.0, 0.0], weight=weight, idx=(2, 3))
        gp = {"restarts": c.gp_restarts, "max_iter": c.gp_max_iter, "seed": c.seed}
        pc = PilcoConfig(
            n_basis=c.n_basis,
            u_max=(c.u_max_nm,),
            horizon=c.horizon,
            optim=OptimConfig(max_evals=c.max_evals, max_iter=c.max_evals, time_limit_s=c.time_limit_s),
            gp=GPTrainConfig(**gp),
            sparse=SparseGPConfig(n_inducing=c.n_inducing, **gp),
            max_exact=c.max_exact,
            policy_restarts=c.policy_restarts,
            exploration=c.exploration,
            seed=c.seed,
            device=c.device,
        )
        self.agent = Pilco(spec, cost, pc)
        # the device it runs on, as picked (`device = "auto"`: CUDA where torch has it)
        log.info("PILCO on %s", self.agent.device)
        self.iterations = 0

    def warm_start(self, tensors: dict) -> None:
        """Start the next search from these policy tensors (the package the joint runs)."""
        self.agent.warm_start(tensors)

    def train(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> TrainResult:
        c = self.cfg
        t0 = time.perf_counter()
        fit = self.agent.fit_dynamics(states, actions, next_states)
        t1 = time.perf_counter()
        m0 = np.asarray(c.mu0, dtype=float)
        s0 = np.diag(np.asarray(c.s0_diag, dtype=float))
        res = self.agent.optimize_policy(m0, s0)
        t2 = time.perf_counter()
        self.iterations += 1
        predicted = self.agent.predicted_cost(m0, s0, res)  # without the search's exploration term
        metrics = {
            "predicted_cost": predicted,
            "initial_cost": float(res.initial),
            "transitions_count": float(len(states)),
            "gp_fit_s": t1 - t0,
            "policy_search_s": t2 - t1,
            "policy_evals_count": float(res.n_evals),
            "iteration_count": float(self.iterations),
            "gp_sparse_count": float(bool(fit.get("sparse", False))),
        }
        return TrainResult(self.agent.policy_tensors(), predicted, float(res.initial), metrics)
