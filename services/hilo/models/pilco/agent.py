"""The PILCO learner: fit the GP dynamics from transitions, optimise the policy on the long-term
prediction, hand the policy out as tensors or as a fast numpy controller."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .cost import SaturatingCost
from .kernels import DTYPE, CholeskyError, ExactGP, GPFitError, GPPosterior, GPTrainConfig
from .moment_matching import augment_np
from .optimize import OptimConfig, OptimResult, minimize
from .policies import LinearPolicy, RBFPolicy, policy_from_tensors
from .prediction import StateSpec, rollout
from .sparse import SparseGP, SparseGPConfig

log = logging.getLogger(__name__)


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


@dataclass
class PilcoConfig:
    n_basis: int = 30  # RBF policy size (pendulum: 30, assist: 20, squat: 100 in the paper)
    policy: str = "rbf"  # "rbf" (Eq. 12) or "linear"
    u_max: tuple[float, ...] = (2.0,)
    horizon: int = 40
    max_exact: int = 400  # above this many transitions use the FITC GP (exact moment matching is O(E^2 n^2))
    gp: GPTrainConfig = field(default_factory=GPTrainConfig)
    sparse: SparseGPConfig = field(default_factory=SparseGPConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    seed: int = 0
    device: str = "auto"  # "auto": CUDA when present
    # floor on the RBF policy's initial length-scales (input units); None: the spread of the visited
    # states alone, which for an input that barely moved so far (cos theta hanging down) is tiny
    policy_ls_min: float | None = None
    # floor on the spread (std, input units) of the initial RBF centres; None: the visited spread
    policy_spread_min: float | None = None
    # restarts of the policy search from fresh random policies when a start stops before the budget
    # (see optimize_policy); the lowest predicted J is kept. 0: the warm start alone (pendulum: its
    # budget is always spent)
    policy_restarts: int = 0
    # random draws screened per restart: forward passes only, ~1/4 of an evaluation each
    policy_screen: int = 8
    # b in the search's objective J = sum_t E[c_t] + b sd[c_t] (PILCO's cost.expl): b < 0 draws the policy
    # towards states the model is unsure of, where the expected saturating cost alone, at a minimum on
    # the edge of the data, only sees risk (see hilo.evaluation.assist); 0: the expected cost alone
    exploration: float = 0.0
    threads: int | None = 1  # torch CPU threads while fitting/planning: these small dense ops run fastest
    # on one thread (the agent test: 18 s on 2 threads vs 2.5 s on 1 on a loaded 2-core machine); None: leave


@contextlib.contextmanager
def _threads(n: int | None):
    if n is None:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


class Pilco:
    def __init__(self, spec: StateSpec, cost: SaturatingCost, config: PilcoConfig | None = None):
        self.spec, self.config = spec, config or PilcoConfig()
        self.device = default_device() if self.config.device == "auto" else torch.device(self.config.device)
        self.cost = cost.to(self.device)
        self.gen = torch.Generator().manual_seed(self.config.seed)
        self.exact = ExactGP(self.config.gp)
        self.sparse = SparseGP(self.config.sparse)
        self.model: ExactGP | SparseGP | None = None
        self.dyn: GPPosterior | None = None
        self.policy: RBFPolicy | LinearPolicy | None = None
        self._inputs: np.ndarray | None = None
        # the last policy search's starts: (start, J0, J, evals, why it stopped)
        self.last_starts: list[tuple[str, float, float, int, str]] = []

    # ---- model -------------------------------------------------------------------------------------
    def gp_inputs_np(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        z = augment_np(states, self.spec.angle_idx)
        return np.concatenate([z[:, list(self.spec.gp_idx)], actions.reshape(len(states), -1)], 1)

    def fit_dynamics(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> dict:
        """Fit one GP per state dimension on (z[dyn_idx], u) -> x' - x; factorise once for planning."""
        states = np.asarray(states, np.float64)
        next_states = np.asarray(next_states, np.float64)
        actions = np.asarray(actions, np.float64).reshape(len(states), -1)
        if states.shape != next_states.shape or states.shape[1] != self.spec.state_dim:
            raise GPFitError(f"states {states.shape} / next states {next_states.shape} do not match the spec")
        ok = np.isfinite(states).all(1) & np.isfinite(next_states).all(1) & np.isfinite(actions).all(1)
        if not ok.all():
            log.warning("dropping %d non-finite transitions", int((~ok).sum()))
            states, actions, next_states = states[ok], actions[ok], next_states[ok]
        x = torch.as_tensor(self.gp_inputs_np(states, actions), dtype=DTYPE, device=self.device)
        y = torch.as_tensor(next_states - states, dtype=DTYPE, device=self.device)
        self._inputs = augment_np(states, self.spec.angle_idx)[:, list(self.spec.pol_idx)]
        t0 = time.perf_counter()
        sparse = x.shape[0] > self.config.max_exact
        with _threads(self.config.threads):
            self.model = (self.sparse if sparse else self.exact).fit(x, y)
            self.dyn = self.model.posterior()
        return {
            "seconds": time.perf_counter() - t0,
            "n": int(x.shape[0]),
            "sparse": sparse,
            "nlml": self.model.nlml,
        }

    # ---- policy ------------------------------------------------------------------------------------
    def _init_policy(self) -> None:
        c = self.config
        n_in = len(self.spec.pol_idx)
        if c.policy == "linear":
            self.policy = LinearPolicy.random(n_in, c.u_max, self.gen)
        elif c.policy == "rbf":
            if self._inputs is not None and len(self._inputs) > 1:
                mean, cov = self._inputs.mean(0), np.cov(self._inputs.T).reshape(n_in, n_in)
            else:
                mean, cov = np.zeros(n_in), np.eye(n_in)
            if c.policy_spread_min is not None:  # widen where the visited spread is narrower
                var = np.diag(cov)
                cov = cov + np.diag(np.maximum(c.policy_spread_min**2 - var, 0.0))
            self.policy = RBFPolicy.random(c.n_basis, mean, cov, c.u_max, self.gen)
            ls = np.sqrt(np.diag(cov)) + 1e-3
            if c.policy_ls_min is not None:
                ls = np.maximum(ls, c.policy_ls_min)
            with torch.no_grad():  # length-scales start at the spread of the visited states
                self.policy.log_ls.copy_(torch.log(torch.as_tensor(ls))[None])
        else:
            raise ValueError(f"unknown policy {c.policy!r}")
        self.policy.to(self.device)

    def objective(self, m0, s0, horizon: int | None = None) -> torch.Tensor:
        if self.dyn is None:
            raise RuntimeError("fit_dynamics() before planning")
        j, *_ = rollout(self.spec, m0, s0, horizon or self.config.horizon, self.dyn, self.policy, self.cost,
                        self.config.exploration)  # fmt: skip
        return j

    def _t(self, a) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a, np.float64), dtype=DTYPE, device=self.device)

    def _predicted_j(self, m0, s0, horizon) -> float:
        """J of the current policy, forward pass only; inf where the prediction fails."""
        with torch.no_grad():
            try:
                j = float(self.objective(m0, s0, horizon))
            except (CholeskyError, torch.linalg.LinAlgError):
                return math.inf
        return j if math.isfinite(j) else math.inf

    def _screened_random_policy(self, m0, s0, horizon, n: int):
        """The best of n fresh random policies by predicted J (forward passes only, no gradient)."""
        best, best_j = None, math.inf
        for _ in range(max(1, n)):
            self._init_policy()
            j = self._predicted_j(m0, s0, horizon)
            if best is None or j < best_j:
                best, best_j = self.policy, j
        self.policy = best
        return best

    def optimize_policy(
        self, m0, s0, horizon: int | None = None, optim: OptimConfig | None = None
    ) -> OptimResult:
        """Minimise J = sum_{t=1..H} E[c(x_t)] (+ the `exploration` term) from x_0 ~ N(m0, s0) over the
        policy parameters.

        Starts from the previous policy (warm start; a random one the first time). With
        `policy_restarts` > 0, the first start is the lower predicted J of the warm start and the best
        of `policy_screen` random draws, and a start that stops before its budget is spent (a stationary point, a
        stalled line search: e.g. a policy whose squashed output saturated, where J is flat) hands the
        rest of the budget to a fresh random policy, the best of `policy_screen` draws by predicted J;
        the lowest predicted J over all starts wins. The first time, the random start is screened too.
        The result sums evaluations and seconds over all starts (screening included)."""
        c = self.config
        cfg = optim or c.optim
        m0, s0 = self._t(m0), self._t(s0)
        t0 = time.perf_counter()
        warm = self.policy
        results: list[tuple[OptimResult, torch.nn.Module, str]] = []
        evals_left = cfg.max_evals
        for k in range(1 + max(0, c.policy_restarts)):
            if k > 0 and cfg.time_limit_s > 0 and time.perf_counter() - t0 > 0.8 * cfg.time_limit_s:
                # too little time left for a restart: its screening alone (policy_screen forward passes)
                # ran a search 1.7 s past its 19 s limit (pendulum, 320 transitions)
                break
            if k == 0 and warm is not None and c.policy_restarts > 0:
                # the first start is the lower predicted J of the warm start and the screened random
                # draw: a previous policy that the new data show to be bad does not hold the search
                j_warm = self._predicted_j(m0, s0, horizon)
                cand = self._screened_random_policy(m0, s0, horizon, c.policy_screen)
                j_rand = self._predicted_j(m0, s0, horizon)
                if j_warm <= j_rand:
                    self.policy, label = warm, "warm"
                else:
                    self.policy, label = cand, f"random{c.policy_screen}"
                log.info("first start: warm J %.4g, screened random J %.4g -> %s", j_warm, j_rand, label)
            elif k == 0 and warm is not None:
                label = "warm"
            elif c.policy_restarts == 0:
                self._init_policy()
                label = "random"
            else:
                self._screened_random_policy(m0, s0, horizon, c.policy_screen)
                label = f"random{c.policy_screen}"
            time_left = cfg.time_limit_s - (time.perf_counter() - t0) if cfg.time_limit_s > 0 else 0.0
            if cfg.time_limit_s > 0 and time_left < 0.05 * cfg.time_limit_s:
                if k > 0:
                    break
                # the screening spent the limit: the first start still gets its first evaluation
                # (a limit <= 0 would mean none at all)
                time_left = 1e-3
            cfg_k = dataclasses.replace(cfg, max_evals=evals_left, time_limit_s=time_left)
            try:
                r = minimize(list(self.policy.parameters()), lambda: self.objective(m0, s0, horizon), cfg_k)
            except RuntimeError as e:  # no finite value from this start: another may still succeed
                log.warning("policy start %d (%s) failed: %s", k, label, e)
                r = None
            if r is not None:
                results.append((r, self.policy, label))
                evals_left -= r.n_evals
                log.info("policy start %d (%s): J %.4g -> %.4g in %d evals (%s), %.2f s", k, label, r.initial,
                         r.value, r.n_evals, r.reason, r.seconds)  # fmt: skip
                if r.reason in ("max_evals", "time_limit", "max_iter"):
                    break  # the budget is spent: this start was still improving
            if evals_left <= 0:
                break
        if not results:
            if warm is not None:
                self.policy = warm
            raise RuntimeError("policy optimisation found no finite objective value; policy left unchanged")
        r, self.policy, label = min(results, key=lambda x: x[0].value)
        self.last_starts = [(lb, x.initial, x.value, x.n_evals, x.reason) for x, _, lb in results]
        # seconds always cover the whole search, the screening included (the <= 20 s target)
        r = dataclasses.replace(r, seconds=time.perf_counter() - t0)
        if len(results) > 1 or label != "warm":
            r = dataclasses.replace(r, initial=results[0][0].initial, n_evals=sum(x.n_evals for x, _, _ in results),
                                    reason=f"{label}: {r.reason}")  # fmt: skip
        log.info("policy J %.4g -> %.4g in %d evals, %.2f s", r.initial, r.value, r.n_evals, r.seconds)
        return r

    def predict(self, m0, s0, horizon: int | None = None):
        """Predicted state means (H+1, D), covariances (H+1, D, D), expected costs (H,), numpy."""
        with torch.no_grad():
            _, ms, ss, cs = rollout(self.spec, self._t(m0), self._t(s0), horizon or self.config.horizon, self.dyn,
                                    self.policy, self.cost)  # fmt: skip
        return ms.cpu().numpy(), ss.cpu().numpy(), cs.cpu().numpy()

    def predicted_cost(self, m0, s0, result: OptimResult | None = None) -> float:
        """sum_t E[c(x_t)] of the current policy: the search's J without its exploration term (`result`,
        the search's own outcome, is that value already when there is no such term)."""
        if result is not None and not self.config.exploration:
            return float(result.value)
        return float(self.predict(m0, s0)[2].sum())

    def policy_tensors(self) -> dict[str, torch.Tensor]:
        return policy_to_tensors(self.policy, self.spec)

    def warm_start(self, tensors: dict[str, torch.Tensor]) -> None:
        """The next search starts from this policy (`policy_tensors` of another agent, a saved package's
        tensors): a learner restarted in the middle of a session goes on from the policy the joint runs,
        not from a random one. ValueError where it is not a policy of this agent's state layout."""
        spec = tuple(int(v) for v in tensors.get("spec_policy_idx", torch.tensor([], dtype=torch.int64)))
        if spec != tuple(self.spec.pol_idx) or int(tensors["spec_state_dim"][0]) != self.spec.state_dim:
            raise ValueError(f"policy for inputs {spec}, this agent's are {tuple(self.spec.pol_idx)}")
        pol = policy_from_tensors({k: v for k, v in tensors.items() if not k.startswith("spec_")})
        kind = LinearPolicy if self.config.policy == "linear" else RBFPolicy
        if not isinstance(pol, kind):
            raise ValueError(f"a {type(pol).__name__}, this agent searches a {kind.__name__}")
        self.policy = pol.to(self.device)

    def controller(self) -> StateController:
        return StateController(self.spec, self.policy)


def policy_to_tensors(policy, spec: StateSpec) -> dict[str, torch.Tensor]:
    """Policy parameters plus the state layout, all as CPU tensors (safetensors-ready)."""
    t = {k: v.cpu() for k, v in policy.to_tensors().items()}
    t["spec_state_dim"] = torch.tensor([spec.state_dim], dtype=torch.int64)
    t["spec_angle_idx"] = torch.tensor(list(spec.angle_idx), dtype=torch.int64)
    t["spec_policy_idx"] = torch.tensor(list(spec.pol_idx), dtype=torch.int64)
    return t


def controller_from_tensors(t: dict[str, torch.Tensor]) -> StateController:
    spec = StateSpec(int(t["spec_state_dim"][0]), tuple(int(i) for i in t["spec_angle_idx"]),
                     policy_idx=tuple(int(i) for i in t["spec_policy_idx"]))  # fmt: skip
    pol = policy_from_tensors({k: v for k, v in t.items() if not k.startswith("spec_")})
    return StateController(spec, pol)


class StateController:
    """Raw state (numpy) in, torque(s) out: augments angles with sin/cos like the planner did. ~20 us."""

    def __init__(self, spec: StateSpec, policy):
        self.spec = spec
        self.policy = policy
        self._c = policy.controller()
        self._pi = list(spec.pol_idx)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float64).reshape(-1)
        if x.shape[0] != self.spec.state_dim:
            raise ValueError(f"state has {x.shape[0]} entries, expected {self.spec.state_dim}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"non-finite state {x}: refusing to compute a torque")
        return self._c(augment_np(x, self.spec.angle_idx)[self._pi])

    def act(self, x: np.ndarray) -> float:
        """First (or only) torque as a float."""
        return float(self(x)[0])
