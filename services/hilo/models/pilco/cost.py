"""Saturating cost c(z) = 1 - exp(-0.5 (z - z*)^T W (z - z*)) and its exact expectation under
z ~ N(m, S): 1 - |I + S W|^-1/2 exp(-0.5 (m - z*)^T W (I + S W)^-1 (m - z*)), and its variance:
with r_k = E[exp(-k/2 d^T W d)] = |I + k S W|^-1/2 exp(-k/2 (m - z*)^T W (I + k S W)^-1 (m - z*)),
var[c] = r_2 - r_1^2 (c and 1 - c share their variance; W scaled by k is again a saturating cost's).

W is the weight matrix in the exponent: the paper's T / sigma_c^2 (Eq. 6 with T read as a weight, since
T_s = 0 makes T^-1 undefined)."""

from __future__ import annotations

import numpy as np
import torch

from . import implementation as impl
from .kernels import DTYPE


def _gauss_exp(d: torch.Tensor, s: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """E[exp(-0.5 (z - z*)^T W (z - z*))] for z - z* ~ N(d, s): |I + S W|^-1/2 exp(-0.5 d^T W (I + S W)^-1 d)."""
    eye = torch.eye(d.shape[0], dtype=d.dtype, device=d.device)
    isw = torch.linalg.solve(eye + w @ s, w)  # W (I + S W)^-1 = (I + W S)^-1 W, symmetric
    return torch.exp(-0.5 * d @ isw @ d) / torch.sqrt(torch.linalg.det(eye + s @ w))


class _ExpectedCost(torch.autograd.Function):
    """1 - |I + S W|^-1/2 exp(-0.5 d^T isw d), isw = W (I + S W)^-1, with its gradient written out
    (one node per step instead of a dozen): with E = 1 - c and b = isw d,
    dc/dd = E b and dc/dS = -0.5 E (b b^T - isw). numpy on the CPU, torch elsewhere (`xp`)."""

    @staticmethod
    @np.errstate(all="ignore")  # NaN from a wild line-search step: the optimiser's wall
    def forward(ctx, d, s, w):
        use_np = impl.numpy_backend(d)
        xp = np if use_np else torch
        d, s, w = impl.to_backend((d, s, w), use_np)
        eye = xp.eye(d.shape[0]) if use_np else torch.eye(d.shape[0], dtype=d.dtype, device=d.device)
        isw = xp.linalg.solve(eye + w @ s, w)
        isw = 0.5 * (isw + isw.T)
        e = xp.exp(-0.5 * d @ isw @ d) / xp.sqrt(xp.linalg.det(eye + s @ w))
        ctx.use_np = use_np
        ctx.saved = (isw @ d, isw, e)
        return impl.from_backend((1.0 - e,), use_np)[0]

    @staticmethod
    @np.errstate(all="ignore")
    def backward(ctx, g):
        b, isw, e = ctx.saved
        ge = (float(g) if ctx.use_np else g) * e
        return *impl.from_backend((ge * b, -0.5 * ge * (b[:, None] * b[None, :] - isw)), ctx.use_np), None


class SaturatingCost:
    def __init__(self, target, weight, idx=None):
        """target (P,) or a trajectory (H, P) (row t-1 is the target of x_t), weight (P, P) symmetric PSD,
        idx: which entries of the (augmented) state it reads."""
        target = torch.as_tensor(np.asarray(target, dtype=np.float64), dtype=DTYPE)
        self.trajectory = target if target.ndim == 2 else None
        self.target = target[0] if target.ndim == 2 else target
        w = torch.as_tensor(np.asarray(weight, dtype=np.float64), dtype=DTYPE)
        if w.ndim == 1:
            w = torch.diag(w)
        if w.shape != (self.target.shape[0],) * 2:
            raise ValueError(f"weight {tuple(w.shape)} does not match target {tuple(self.target.shape)}")
        if not torch.allclose(w, w.T) or torch.linalg.eigvalsh(w).min() < -1e-12:
            raise ValueError("cost weight must be symmetric positive semi-definite")
        self.weight = w
        self.idx = list(range(self.target.shape[0])) if idx is None else list(idx)

    def to(self, device) -> SaturatingCost:
        self.target, self.weight = self.target.to(device), self.weight.to(device)
        if self.trajectory is not None:
            self.trajectory = self.trajectory.to(device)
        return self

    def target_at(self, t: int | None) -> torch.Tensor:
        if self.trajectory is None or t is None:
            return self.target
        return self.trajectory[min(t, self.trajectory.shape[0] - 1)]

    def _offset(self, m: torch.Tensor, s: torch.Tensor, t: int | None) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean of z - z*, covariance of z) on idx, from the full (augmented) state; t = 1..H."""
        return m[self.idx] - self.target_at(None if t is None else t - 1), s[self.idx][:, self.idx]

    def expected(self, m: torch.Tensor, s: torch.Tensor, t: int | None = None) -> torch.Tensor:
        """E[c(z_t)] for z ~ N(m, s) given on the full (augmented) state; selects idx; t = 1..H."""
        d, si = self._offset(m, s, t)
        if self.weight.requires_grad or impl.reference():
            return 1.0 - _gauss_exp(d, si, self.weight)
        return _ExpectedCost.apply(d, si, self.weight)

    def variance(self, m: torch.Tensor, s: torch.Tensor, t: int | None = None) -> torch.Tensor:
        """var[c(z_t)] for z ~ N(m, s), as `expected` reads its arguments: r_2 - r_1^2 (module docstring)."""
        d, si = self._offset(m, s, t)
        r1, r2 = _gauss_exp(d, si, self.weight), _gauss_exp(d, si, 2.0 * self.weight)
        return (r2 - r1**2).clamp_min(0.0)  # >= 0 exactly; the clamp takes rounding below zero

    def value_np(self, z: np.ndarray) -> np.ndarray:
        """c(z) for deterministic (augmented) states z (..., Dz); with a trajectory z is (H, Dz), x_1..x_H."""
        tg = self.target if self.trajectory is None else self.trajectory[: np.asarray(z).shape[0]]
        d = np.asarray(z)[..., self.idx] - tg.cpu().numpy()
        w = self.weight.cpu().numpy()
        return 1.0 - np.exp(-0.5 * np.einsum("...i,ij,...j->...", d, w, d))
