"""Long-term prediction: propagate N(m, S) of the state through (augment angles with sin/cos) ->
policy -> GP dynamics -> x + delta, chaining cross-covariances through the joint Gaussian as PILCO does,
and sum the expected cost over x_1..x_H."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .cost import SaturatingCost
from .kernels import DTYPE, GPPosterior
from .moment_matching import angle_augmentation, gp_moments, trig_moments


@dataclass(frozen=True)
class StateSpec:
    """Layout of z = [x (D), sin th_1, cos th_1, ...] with th_k = x[angle_idx[k]].

    policy_idx / dyn_idx index z: the policy and the GP see the angles only through sin and cos (never
    the raw, unbounded angle). The GP's inputs are z[dyn_idx] followed by the actions; it predicts x' - x."""

    state_dim: int
    angle_idx: tuple[int, ...] = ()
    policy_idx: tuple[int, ...] | None = None
    dyn_idx: tuple[int, ...] | None = None
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def aug_dim(self) -> int:
        return self.state_dim + 2 * len(self.angle_idx)

    def _default_idx(self) -> tuple[int, ...]:
        return tuple(i for i in range(self.aug_dim) if i not in self.angle_idx)

    @property
    def pol_idx(self) -> tuple[int, ...]:
        return self.policy_idx if self.policy_idx is not None else self._default_idx()

    @property
    def gp_idx(self) -> tuple[int, ...]:
        return self.dyn_idx if self.dyn_idx is not None else self._default_idx()

    def trig(self, device):
        key = ("trig", str(device))
        if key not in self._cache:
            self._cache[key] = angle_augmentation(len(self.angle_idx), DTYPE, device)
        return self._cache[key]


def _sel(spec: StateSpec, name: str, idx, device):
    """A slice when the indices are contiguous (a view, no copy), else a cached index tensor."""
    key = (name, str(device))
    if key not in spec._cache:
        idx = list(idx)
        if idx and idx == list(range(idx[0], idx[-1] + 1)):
            spec._cache[key] = slice(idx[0], idx[-1] + 1)
        else:
            spec._cache[key] = torch.tensor(idx, dtype=torch.long, device=device)
    return spec._cache[key]


def _rows(t, sel):
    return t[sel] if isinstance(sel, slice) else t.index_select(0, sel)


def _cols(t, sel):
    return t[:, sel] if isinstance(sel, slice) else t.index_select(1, sel)


def augment(spec: StateSpec, m: torch.Tensor, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint Gaussian of z = [x, sin/cos(angles)]."""
    if not spec.angle_idx:
        return m, s
    ai = _sel(spec, "ang", spec.angle_idx, m.device)
    a, ph, amp = spec.trig(m.device)
    s_xa = _cols(s, ai)  # cov[x, th]
    ma, sa, ca = trig_moments(_rows(m, ai), _rows(s_xa, ai), a, ph, amp)
    cxa = s_xa @ ca
    mz = torch.cat([m, ma])
    sz = torch.cat([torch.cat([s, cxa], 1), torch.cat([cxa.T, sa], 1)], 0)
    return mz, sz


def step(spec: StateSpec, mz, sz, dyn: GPPosterior, policy, pol_post) -> tuple[torch.Tensor, torch.Tensor]:
    """One step from the augmented state distribution N(mz, sz) to N(m', S') of the next raw state."""
    d = spec.state_dim
    pi = _sel(spec, "pol", spec.pol_idx, mz.device)
    gi = _sel(spec, "dyn", spec.gp_idx, mz.device)
    s_zp = _cols(sz, pi)
    mu, su, cu = policy.moments(_rows(mz, pi), _rows(s_zp, pi), pol_post)
    czu = s_zp @ cu  # cov[z, u]
    s_zg = _cols(sz, gi)
    czu_g = _rows(czu, gi)
    mg = torch.cat([_rows(mz, gi), mu])
    sg = torch.cat([torch.cat([_rows(s_zg, gi), czu_g], 1), torch.cat([czu_g.T, su], 1)], 0)
    md, sd, cd = gp_moments(dyn, mg, sg)
    cxd = torch.cat([s_zg[:d], czu[:d]], 1) @ cd  # cov[x, delta]
    m_next = mz[:d] + md
    s_next = sz[:d, :d] + sd + cxd + cxd.T
    return m_next, 0.5 * (s_next + s_next.T)


def rollout(
    spec: StateSpec,
    m0,
    s0,
    horizon: int,
    dyn: GPPosterior,
    policy,
    cost: SaturatingCost | None = None,
    exploration: float = 0.0,
):
    """Returns (J, means (H+1, D), covs (H+1, D, D), expected costs (H,)) with J = sum_{t=1..H} E[c(x_t)]
    + b sd[c(x_t)], b = `exploration` (PILCO's `cost.expl`: b < 0 favours what the model is unsure of,
    b > 0 is cautious; 0: the expected cost alone). The policy's alpha is solved once here; the dynamics
    posterior was factorised by the caller."""
    pol_post = policy.posterior()
    # float64 throughout (a float32 start failed deep inside with "expected m1 and m2 to have the same dtype")
    m, s = torch.as_tensor(m0, dtype=DTYPE), torch.as_tensor(s0, dtype=DTYPE)
    mz, sz = augment(spec, m, s)
    ms, ss, cs, sds = [m], [s], [], []
    for t in range(1, horizon + 1):
        m, s = step(spec, mz, sz, dyn, policy, pol_post)
        mz, sz = augment(spec, m, s)
        ms.append(m)
        ss.append(s)
        if cost is not None:
            cs.append(cost.expected(mz, sz, t))
            if exploration:
                sds.append(torch.sqrt(cost.variance(mz, sz, t).clamp_min(1e-12)))
    costs = torch.stack(cs) if cs else torch.zeros(0, dtype=DTYPE)
    j = costs.sum() + exploration * torch.stack(sds).sum() if sds else costs.sum()
    return j, torch.stack(ms), torch.stack(ss), costs
