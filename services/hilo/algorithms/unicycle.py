"""The unicycle model, batched in torch: the planner's transition model g(x^R, u^R)."""

from __future__ import annotations

import torch


def rollout(pose: torch.Tensor, u: torch.Tensor, dt: float) -> torch.Tensor:
    """pose (N, 3) [x, y, theta], u (N, T, 2) [v, w] -> poses after each step, (N, T, 3).

    Exact integration of a constant (v, w) over dt (arc), with the straight-line limit for small w.
    The headings are a cumulative sum, so every step is computed at once: a loop over the T steps
    costs ~20 tiny tensor operations per step, whose fixed cost is most of a planner tick."""
    v, w = u[..., 0], u[..., 1]
    dth = w * dt
    th_end = pose[:, 2:3] + torch.cumsum(dth, dim=1)
    th_start = th_end - dth
    small = dth.abs() < 1e-6
    safe_w = torch.where(small, torch.ones_like(w), w)
    mid = th_start + 0.5 * dth
    sx = torch.where(small, v * dt * torch.cos(mid), v / safe_w * (torch.sin(th_end) - torch.sin(th_start)))
    sy = torch.where(small, v * dt * torch.sin(mid), -v / safe_w * (torch.cos(th_end) - torch.cos(th_start)))
    x = pose[:, 0:1] + torch.cumsum(sx, dim=1)
    y = pose[:, 1:2] + torch.cumsum(sy, dim=1)
    return torch.stack([x, y, th_end], dim=-1)
