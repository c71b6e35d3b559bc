"""PILCO in pure torch (float64): GP dynamics, analytic moment matching, RBF/linear policies with sine
squashing, saturating cost, long-term prediction, gradient-based policy search (Deisenroth & Rasmussen
2011; the assist paper's Sec. III).

API for the learner and assist services::

    from hilo.models.pilco import Pilco, PilcoConfig, SaturatingCost, StateSpec
    spec = StateSpec(state_dim=4)                        # [theta, theta_dot, E_r, E_l]; angle_idx=(0,)
    cost = SaturatingCost(target=[0, 0], weight=W, idx=(2, 3))   # weight in the exponent
    agent = Pilco(spec, cost, PilcoConfig(n_basis=20, u_max=(10.0,), horizon=30))
    agent.fit_dynamics(states, actions, next_states)     # numpy (n, D), (n, F), (n, D)
    agent.optimize_policy(m0, S0)                        # minimises sum_{t=1..H} E[c(x_t)]
    tensors = agent.policy_tensors()                     # dict[str, Tensor]: safetensors.torch.save(...)
    ctrl = controller_from_tensors(tensors)              # rebuild anywhere (no torch work per call)
    u = ctrl.act(x)                                      # numpy state in, float torque out (~20 us)

Notes: float64 throughout; tensors live on CUDA when present (`PilcoConfig.device`); fitting and planning
run on one torch thread by default (`PilcoConfig.threads`), fastest for these small dense ops;
`moment_matching.enable_compile()` opts in to torch.compile (little gain over the eager path after a
compile of over a minute). The dynamics GP is factorised once per `fit_dynamics` (`GPPosterior`), the policy's N x N
matrix once per objective evaluation, never per time step. Failures raise `GPFitError` /
`CholeskyError`; the optimiser keeps the best finite parameters, and controllers refuse non-finite
states.

Modules: `kernels` (SE-ARD, robust Cholesky, exact GP + marginal-likelihood training), `sparse` (FITC,
shared inducing inputs), `moment_matching` (GP and trig blocks), `policies`, `cost`, `prediction`
(long-term prediction), `optimize` (L-BFGS, scipy L-BFGS-B, Adam), `agent` (the learner)."""

from .agent import Pilco, PilcoConfig, StateController, controller_from_tensors, policy_to_tensors
from .cost import SaturatingCost
from .kernels import CholeskyError, ExactGP, GPFitError, GPPosterior, GPTrainConfig
from .moment_matching import gp_moments, trig_moments
from .optimize import OptimConfig, OptimResult, minimize
from .policies import LinearPolicy, RBFPolicy, policy_from_tensors
from .prediction import StateSpec, rollout
from .sparse import SparseGP, SparseGPConfig

__all__ = [
    "CholeskyError", "ExactGP", "GPFitError", "GPPosterior", "GPTrainConfig", "LinearPolicy", "OptimConfig",
    "OptimResult", "Pilco", "PilcoConfig", "RBFPolicy", "SaturatingCost", "SparseGP", "SparseGPConfig",
    "StateController", "StateSpec", "controller_from_tensors", "gp_moments", "minimize", "policy_from_tensors",
    "policy_to_tensors", "rollout", "trig_moments",
]  # fmt: skip
