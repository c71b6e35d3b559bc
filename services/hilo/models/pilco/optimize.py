"""Policy optimisation: minimise J(theta) with its autograd gradient. Methods, side by side:
- "lbfgs": torch L-BFGS with a strong-Wolfe line search (the default; PILCO used CG / BFGS);
- "scipy": scipy's L-BFGS-B on the flattened parameters;
- "adam": Adam with a fixed step, for comparison.
All keep the best finite parameters seen, so a NaN objective can never leave NaN in the policy."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from .kernels import CholeskyError

log = logging.getLogger(__name__)


@dataclass
class OptimConfig:
    method: str = "lbfgs"  # best J per second on the pendulum in `hilo bench pilco`
    max_iter: int = 60  # L-BFGS iterations; J changes < 1e-3 after ~50 on the pendulum
    max_evals: int = 120  # objective+gradient evaluations (line searches included)
    # issue target <= 20 s per optimisation; the last evaluation overruns the limit by at most one
    # objective+gradient (< 0.5 s at 400 transitions here); <= 0: no limit
    time_limit_s: float = 19.0
    adam_lr: float = 0.02
    history: int = 50


@dataclass
class OptimResult:
    value: float
    initial: float
    n_evals: int
    seconds: float
    method: str
    # why it stopped: "max_evals", "time_limit", "grad_tol" (a stationary point at the tolerance),
    # "change_tol" (J or the step stalled), "max_iter", "converged" (scipy), "budget" (adam)
    reason: str = ""
    grad_max: float = math.nan  # max |dJ/dtheta| at the returned parameters (nan: not known)

    @property
    def seconds_per_eval(self) -> float:
        return self.seconds / max(self.n_evals, 1)


class _Tracker:
    """Evaluates J, counts, keeps the best finite parameters, enforces the time budget."""

    def __init__(self, params: list[torch.Tensor], objective: Callable[[], torch.Tensor], cfg: OptimConfig):
        self.params, self.objective, self.cfg = params, objective, cfg
        self.best = math.inf
        self.best_params = [p.detach().clone() for p in params]
        self.n = 0
        self.t0 = time.perf_counter()
        self.initial = math.nan
        self.best_grad_max = math.nan
        self.last_grad_max = math.nan
        self.reason = ""

    def out_of_budget(self) -> bool:
        limit = self.cfg.time_limit_s  # <= 0: no time limit, only max_evals
        if self.n >= self.cfg.max_evals:
            self.reason = "max_evals"
            return True
        if limit > 0 and time.perf_counter() - self.t0 > limit:
            self.reason = "time_limit"
            return True
        return False

    def eval(self) -> tuple[float, list[torch.Tensor] | None]:
        for p in self.params:
            p.grad = None
        self.n += 1
        try:
            v = self.objective()
            ok = bool(torch.isfinite(v))
        except (CholeskyError, torch.linalg.LinAlgError) as e:
            log.debug("objective failed: %s", e)
            ok = False
        if not ok:
            return math.inf, None
        v.backward()
        grads = [p.grad.detach().clone() if p.grad is not None else torch.zeros_like(p) for p in self.params]
        if not all(bool(torch.isfinite(g).all()) for g in grads):
            return math.inf, None
        fv = float(v.detach())
        self.last_grad_max = max(float(g.abs().max()) for g in grads) if grads else 0.0
        if self.n == 1:
            self.initial = fv
        if fv < self.best:
            self.best = fv
            self.best_params = [p.detach().clone() for p in self.params]
            self.best_grad_max = self.last_grad_max
        return fv, grads

    def restore(self) -> None:
        with torch.no_grad():
            for p, b in zip(self.params, self.best_params, strict=True):
                p.copy_(b)


class _Stop(Exception):
    pass


def minimize(
    params: list[torch.Tensor], objective: Callable[[], torch.Tensor], cfg: OptimConfig | None = None
) -> OptimResult:
    cfg = cfg or OptimConfig()
    tr = _Tracker(params, objective, cfg)
    if cfg.method == "lbfgs":
        _run_lbfgs(tr, cfg)
    elif cfg.method == "scipy":
        _run_scipy(tr, cfg)
    elif cfg.method == "adam":
        _run_adam(tr, cfg)
    else:
        raise ValueError(f"unknown optimiser {cfg.method!r} (lbfgs, scipy, adam)")
    tr.restore()
    if not math.isfinite(tr.best):
        raise RuntimeError("policy optimisation found no finite objective value; policy left unchanged")
    res = OptimResult(
        tr.best, tr.initial, tr.n, time.perf_counter() - tr.t0, cfg.method, tr.reason, tr.best_grad_max
    )
    if res.n_evals <= 2:  # never silent: a start this flat is worth a restart elsewhere (agent.py)
        log.warning("policy optimisation stopped after %d evaluations: %s (max |grad| %.2e)", res.n_evals,
                    res.reason, res.grad_max)  # fmt: skip
    return res


def _run_lbfgs(tr: _Tracker, cfg: OptimConfig) -> None:
    opt = torch.optim.LBFGS(tr.params, lr=1.0, max_iter=cfg.max_iter, max_eval=cfg.max_evals,
                            history_size=cfg.history, line_search_fn="strong_wolfe",
                            tolerance_grad=1e-7, tolerance_change=1e-9)  # fmt: skip

    def closure():
        if tr.out_of_budget():
            raise _Stop
        v, g = tr.eval()
        if g is None:  # a wall: the line search backs off
            for p in tr.params:
                p.grad = torch.zeros_like(p)
            return torch.tensor(1e10, dtype=torch.float64)
        for p, gi in zip(tr.params, g, strict=True):
            p.grad = gi
        return torch.tensor(v, dtype=torch.float64)

    try:
        opt.step(closure)
    except _Stop:
        return
    # torch's L-BFGS returns without saying why; read it off its state (same tests as torch.optim.LBFGS)
    st = opt.state[opt._params[0]]
    if st.get("func_evals", 0) >= cfg.max_evals:
        tr.reason = "max_evals"
    elif st.get("n_iter", 0) >= cfg.max_iter:
        tr.reason = "max_iter"
    elif tr.last_grad_max <= opt.defaults["tolerance_grad"]:
        tr.reason = "grad_tol"
    else:
        tr.reason = "change_tol"


def _run_adam(tr: _Tracker, cfg: OptimConfig) -> None:
    opt = torch.optim.Adam(tr.params, lr=cfg.adam_lr)
    while not tr.out_of_budget():
        v, g = tr.eval()
        if g is None:
            tr.restore()
            continue
        for p, gi in zip(tr.params, g, strict=True):
            p.grad = gi
        opt.step()
    tr.reason = tr.reason or "budget"


def _run_scipy(tr: _Tracker, cfg: OptimConfig) -> None:
    from scipy.optimize import minimize as sp_min

    shapes = [p.shape for p in tr.params]
    sizes = [p.numel() for p in tr.params]

    def set_flat(x):
        with torch.no_grad():
            off = 0
            for p, n, sh in zip(tr.params, sizes, shapes, strict=True):
                p.copy_(torch.from_numpy(x[off : off + n]).reshape(sh))
                off += n

    def fun(x):
        if tr.out_of_budget():
            raise _Stop
        set_flat(x)
        v, g = tr.eval()
        if g is None:
            return 1e10, np.zeros_like(x)
        return v, torch.cat([gi.reshape(-1) for gi in g]).cpu().numpy()

    x0 = torch.cat([p.detach().reshape(-1) for p in tr.params]).cpu().numpy()
    try:
        r = sp_min(
            fun, x0, jac=True, method="L-BFGS-B", options={"maxiter": cfg.max_iter, "maxfun": cfg.max_evals}
        )
        tr.reason = f"converged: {r.message}" if r.success else str(r.message)
    except _Stop:
        pass
