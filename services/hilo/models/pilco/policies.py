"""Policies: the RBF network of the paper's Eq. (12) and a linear policy, both squashed by
u = u_max sin(.) to the torque bounds. Each gives exact moments under a Gaussian input (`moments`),
its parameters as a flat dict of tensors (`to_tensors`, for safetensors), and a fast numpy controller
(`controller`) for the 10 Hz loop."""

from __future__ import annotations

import numpy as np
import torch

from .kernels import DTYPE, GPPosterior, safe_cholesky, se_ard
from .moment_matching import gp_moments, trig_moments


def _squash(m, s, c, u_max):
    f = m.shape[0]
    eye = torch.eye(f, dtype=m.dtype, device=m.device)
    ms, ss, cs = trig_moments(m, s, eye, torch.zeros_like(m), u_max)
    return ms, ss, c @ cs


class RBFPolicy(torch.nn.Module):
    """pi(x) = u_max sin(k(M, x)^T alpha), alpha = (K + sn2 I)^-1 t (Eq. 12); parameters: centres M (N, P),
    pseudo-targets t (N, F), log length-scales (F, P). sf2 = 1 fixed (the targets carry the scale)."""

    kind = "rbf"

    def __init__(self, centres: torch.Tensor, targets: torch.Tensor, log_ls: torch.Tensor, u_max: torch.Tensor,
                 sn2: float = 0.01**2):  # fmt: skip
        super().__init__()
        self.centres = torch.nn.Parameter(centres.to(DTYPE).clone())
        self.targets = torch.nn.Parameter(targets.to(DTYPE).clone())
        self.log_ls = torch.nn.Parameter(log_ls.to(DTYPE).clone())
        self.register_buffer("u_max", torch.as_tensor(u_max, dtype=DTYPE).reshape(-1).clone())
        self.register_buffer("sn2", torch.tensor(float(sn2), dtype=DTYPE))

    @classmethod
    def random(cls, n_basis: int, in_mean, in_cov, u_max, gen: torch.Generator | None = None) -> RBFPolicy:
        """Centres drawn from N(in_mean, in_cov), small random targets, unit length-scales (PILCO's start)."""
        in_mean = torch.as_tensor(in_mean, dtype=DTYPE)
        in_cov = torch.as_tensor(in_cov, dtype=DTYPE)
        u_max = torch.as_tensor(u_max, dtype=DTYPE).reshape(-1)
        p, f = in_mean.shape[0], u_max.shape[0]
        # jitter relative to the data on failure (a duplicated EMG channel at large units raised a raw
        # torch LinAlgError out of the policy search)
        lc = safe_cholesky(in_cov + 1e-9 * torch.eye(p, dtype=DTYPE))
        centres = in_mean + torch.randn(n_basis, p, generator=gen, dtype=DTYPE) @ lc.T
        targets = 0.1 * torch.randn(n_basis, f, generator=gen, dtype=DTYPE)
        log_ls = torch.zeros(f, p, dtype=DTYPE)
        return cls(centres, targets, log_ls, u_max)

    @property
    def n_in(self) -> int:
        return self.centres.shape[1]

    def posterior(self) -> GPPosterior:
        """alpha by one Cholesky of the N x N policy matrix: once per objective, not per time step."""
        n = self.centres.shape[0]
        zero = torch.zeros(self.log_ls.shape[0], dtype=DTYPE, device=self.centres.device)
        k = se_ard(self.centres, self.centres, self.log_ls, zero)
        k = k + self.sn2 * torch.eye(n, dtype=DTYPE, device=k.device)
        lc = safe_cholesky(k)
        alpha = torch.cholesky_solve(self.targets.T.unsqueeze(-1), lc).squeeze(-1)
        return GPPosterior(self.centres, alpha, None, self.log_ls, zero)

    def moments(self, m, s, post: GPPosterior | None = None):
        post = post if post is not None else self.posterior()
        mu, su, cu = gp_moments(post, m, s)
        return _squash(mu, su, cu, self.u_max)

    def forward(self, x: torch.Tensor, post: GPPosterior | None = None) -> torch.Tensor:
        post = post if post is not None else self.posterior()
        pre, _ = post.mean_var(x.reshape(-1, self.n_in))
        return self.u_max * torch.sin(pre)

    def to_tensors(self) -> dict[str, torch.Tensor]:
        return {"kind_rbf": torch.ones(1), "centres": self.centres.detach().clone(),
                "targets": self.targets.detach().clone(), "log_ls": self.log_ls.detach().clone(),
                "u_max": self.u_max.clone(), "sn2": self.sn2.reshape(1).clone()}  # fmt: skip

    def controller(self) -> RBFController:
        with torch.no_grad():
            post = self.posterior()
        return RBFController(post.centres.detach().cpu().numpy(), post.beta.detach().cpu().numpy(),
                             torch.exp(-post.log_ls).detach().cpu().numpy(), self.u_max.cpu().numpy())  # fmt: skip


class LinearPolicy(torch.nn.Module):
    """pi(x) = u_max sin(W x + b); parameters W (F, P), b (F,)."""

    kind = "linear"

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor, u_max):
        super().__init__()
        self.weight = torch.nn.Parameter(weight.to(DTYPE).clone())
        self.bias = torch.nn.Parameter(bias.to(DTYPE).clone())
        self.register_buffer("u_max", torch.as_tensor(u_max, dtype=DTYPE).reshape(-1).clone())

    @classmethod
    def random(cls, n_in: int, u_max, gen: torch.Generator | None = None) -> LinearPolicy:
        u_max = torch.as_tensor(u_max, dtype=DTYPE).reshape(-1)
        f = u_max.shape[0]
        return cls(0.1 * torch.randn(f, n_in, generator=gen, dtype=DTYPE), torch.zeros(f, dtype=DTYPE), u_max)

    @property
    def n_in(self) -> int:
        return self.weight.shape[1]

    def posterior(self):
        return None

    def moments(self, m, s, post=None):
        mu = self.weight @ m + self.bias
        su = self.weight @ s @ self.weight.T
        return _squash(mu, 0.5 * (su + su.T), self.weight.T, self.u_max)

    def forward(self, x: torch.Tensor, post=None) -> torch.Tensor:
        return self.u_max * torch.sin(x.reshape(-1, self.n_in) @ self.weight.T + self.bias)

    def to_tensors(self) -> dict[str, torch.Tensor]:
        return {"kind_linear": torch.ones(1), "weight": self.weight.detach().clone(),
                "bias": self.bias.detach().clone(), "u_max": self.u_max.clone()}  # fmt: skip

    def controller(self) -> LinearController:
        return LinearController(self.weight.detach().cpu().numpy(), self.bias.detach().cpu().numpy(),
                                self.u_max.cpu().numpy())  # fmt: skip


def policy_from_tensors(t: dict[str, torch.Tensor]) -> RBFPolicy | LinearPolicy:
    """Rebuild a policy from `to_tensors()` output (e.g. loaded with safetensors.torch.load)."""
    for k, v in t.items():
        if not torch.isfinite(v).all():
            raise ValueError(f"policy tensor {k!r} is not finite")
    if "kind_rbf" in t:
        c, tg, ll = t["centres"], t["targets"], t["log_ls"]
        if c.ndim != 2 or tg.ndim != 2 or tg.shape[0] != c.shape[0] or ll.shape != (tg.shape[1], c.shape[1]):
            raise ValueError(
                f"inconsistent RBF policy shapes {tuple(c.shape)}, {tuple(tg.shape)}, {tuple(ll.shape)}"
            )
        return RBFPolicy(c, tg, ll, t["u_max"], float(t["sn2"].reshape(-1)[0]))
    if "kind_linear" in t:
        return LinearPolicy(t["weight"], t["bias"], t["u_max"])
    raise ValueError(f"unknown policy tensors {sorted(t)}")


class _Controller:
    u_max: np.ndarray
    n_in: int

    def __call__(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=np.float64).reshape(-1)
        if z.shape[0] != self.n_in:
            raise ValueError(f"policy input has {z.shape[0]} entries, expected {self.n_in}")
        if not np.all(np.isfinite(z)):
            raise ValueError(f"non-finite policy input {z}")  # never let NaN reach the actuator
        return self.u_max * np.sin(self._pre(z))


class RBFController(_Controller):
    def __init__(self, centres, alpha, inv_ls, u_max):
        self.centres, self.alpha, self.inv_ls, self.u_max = centres, alpha, inv_ls, u_max
        self.n_in = centres.shape[1]

    def _pre(self, z):
        d = (self.centres[None] - z[None, None]) * self.inv_ls[:, None, :]  # (F, N, P)
        return (self.alpha * np.exp(-0.5 * (d * d).sum(-1))).sum(-1)


class LinearController(_Controller):
    def __init__(self, weight, bias, u_max):
        self.weight, self.bias, self.u_max = weight, bias, u_max
        self.n_in = weight.shape[1]

    def _pre(self, z):
        return self.weight @ z + self.bias


__all__ = ["RBFPolicy", "LinearPolicy", "policy_from_tensors", "RBFController", "LinearController"]
