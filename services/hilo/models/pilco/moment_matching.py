"""Exact moments of functions of a Gaussian input x ~ N(m, S).

Every block returns (M, V, C): the output mean, the output covariance, and C = S^-1 cov[x, f(x)] (the
form PILCO chains through the joint state distribution: cov[z, f] = cov[z, x] C for any z jointly
Gaussian with x). Blocks:
- `gp_moments`: the posterior of independent SE-ARD GPs (exact or FITC), or a deterministic RBF network
  (iK None), under a Gaussian input (Deisenroth 2010, Quinonero-Candela et al. 2003);
- `trig_moments`: amp_k sin(a_k^T x + phase_k), covering sine squashing and the sin/cos augmentation of
  angles."""

from __future__ import annotations

import math

import numpy as np
import torch

from .gp_moments_numpy import GPMomentsNumpy, fixed_weights
from .implementation import from_backend, numpy_backend, reference, to_backend
from .kernels import GPPosterior

_COMPILED = None


def enable_compile() -> None:
    """Opt-in: route GP moment matching through torch.compile (dynamic shapes, so a growing data set
    recompiles rarely); needs a C++ compiler. Measured before the numpy exponent sum: 0.16 s per
    pendulum objective+gradient (200 transitions) against 0.20 s eager, after a 79 s compile on two
    loaded cores, so it is off by default."""
    global _COMPILED
    if _COMPILED is None:
        _COMPILED = torch.compile(_gp_moments_fast, dynamic=True)


def gp_moments(
    post: GPPosterior, m: torch.Tensor, s: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mean (E,), covariance (E, E) and S^-1 cov[x, f] (D, E) of GP outputs at x ~ N(m, s).

    On the CPU the policy search's two GPs (the fixed dynamics, the RBF policy) go through
    `gp_moments_numpy` (gradient written out, one autograd node); a GP whose posterior itself carries a
    gradient, CUDA and the compiled path go through `_gp_moments_fast` (autograd)."""
    if reference():
        return gp_moments_reference(post, m, s)
    if numpy_backend(m) and _COMPILED is None and (post.iK is None or not _needs_grad(post)):
        # the two GPs of the policy search (fixed dynamics, RBF policy): gradient written out, numpy
        w = None if post.iK is None else fixed_weights(post)
        return GPMomentsNumpy.apply(m, s, post.centres, post.beta, post.log_ls, post.log_sf2, w)
    st = _static(post)
    if _COMPILED is not None:
        return _COMPILED(*st, post.iK is not None, m, s)
    return _gp_moments_fast(*st, post.iK is not None, m, s)


def _needs_grad(post: GPPosterior) -> bool:
    return any(t.requires_grad for t in (post.centres, post.beta, post.log_ls, post.log_sf2))


def _pairs(e: int, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Output pairs a <= b (E(E+1)/2 of them) and the (P, E, E) map that puts each at (a, b) and (b, a)."""
    ia, ib = torch.triu_indices(e, e, device=device)
    put = torch.zeros(ia.shape[0], e, e, dtype=torch.float64, device=device)
    k = torch.arange(ia.shape[0], device=device)
    put[k, ia, ib] = 1.0
    put[k, ib, ia] = 1.0
    return ia, ib, put


def _static(post: GPPosterior) -> tuple[torch.Tensor, ...]:
    """Everything that depends on the posterior only, not on the input distribution: computed once per
    posterior (once per policy optimisation for the dynamics, once per objective for the policy) and
    reused over the horizon. Tensors that carry gradients (the policy's) stay in the autograd graph."""
    cache = post.__dict__.setdefault("_mm_static", {})
    if "t" in cache:
        return cache["t"]
    x, beta = post.centres, post.beta
    ia, ib, put = _pairs(beta.shape[0], x.device)
    il = torch.exp(-post.log_ls)  # (E, D)
    il2 = il * il
    xil2 = x[None] * il2[:, None, :]  # (E, n, D): Lambda_a^-1 x_i
    sq = torch.sqrt(il2[ia] + il2[ib])  # (P, D): (Lambda_a^-1 + Lambda_b^-1)^1/2
    sqo = sq[:, :, None] * sq[:, None, :]  # (P, D, D)
    ba, bb = beta.index_select(0, ia), beta.index_select(0, ib)  # (P, n)
    if post.iK is None:  # RBF network: E[f_a f_b] is the bilinear form beta_a^T Q beta_b, no W needed
        w, sf2 = None, post.log_sf2
    else:
        w, sf2 = post.weights[ia, ib], torch.exp(post.log_sf2)  # (P, n, n)
    t = (x, beta, il, il2, xil2, sqo, w, ba, bb, ia, ib, put, post.log_sf2, sf2)
    cache["t"] = t
    return t


def _gp_moments_fast(
    x, beta, il, il2, xil2, sqo, w, ba, bb, ia, ib, put, log_sf2, sf2, has_var: bool, m, s
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The same moments as `_gp_moments_eager` (kept as the reference), with fewer and larger ops:
    posterior-only terms precomputed (`_static`), only the E(E+1)/2 output pairs a <= b, and the
    exponent's row and column terms folded into one matmul."""
    d = x.shape[1]
    eye = torch.eye(d, dtype=m.dtype, device=m.device)
    inp = x - m  # (n, D)

    # mean and input-output covariance; B = Lambda^-1/2 S Lambda^-1/2 + I is SPD
    i_n = inp[None] * il[:, None, :]  # (E, n, D)
    lb_chol = torch.linalg.cholesky(il[:, :, None] * s * il[:, None, :] + eye)
    t = torch.cholesky_solve(i_n.transpose(1, 2), lb_chol).transpose(1, 2)  # (E, n, D) = i_n B^-1
    half_logdet_b = torch.log(torch.diagonal(lb_chol, dim1=-2, dim2=-1)).sum(-1)
    c = torch.exp(log_sf2 - half_logdet_b)
    lb = torch.exp(-0.5 * (i_n * t).sum(-1)) * beta  # (E, n)
    mean = lb.sum(-1) * c
    cio = torch.einsum("end,en->de", t * il[:, None, :], lb) * c  # (D, E)

    # covariance over pairs p = (a, b), a <= b; P = dg^1/2 S dg^1/2 + I, tq = R^-1 S (Eq. 2.53)
    lp = torch.linalg.cholesky(sqo * s + eye)
    tq = (eye - torch.cholesky_solve(eye.expand_as(lp), lp)) / sqo  # (P, D, D), symmetric
    half_logdet_r = torch.log(torch.diagonal(lp, dim1=-2, dim2=-1)).sum(-1)  # (P,)
    ml2 = m * il2  # (E, D)
    xa = xil2 - ml2[:, None, :]  # (E, n, D): Lambda_a^-1 nu_i
    logk = log_sf2[:, None] - 0.5 * (inp[None] * xa).sum(-1)  # (E, n): log k_a(x_i, m)
    if xa.shape[0] == 1:  # one output: the only pair is (0, 0), no gather needed
        xa_a = xa_b = xa
        lk_a = lk_b = logk
    else:
        xa_a, xa_b = xa.index_select(0, ia), xa.index_select(0, ib)  # (P, n, D)
        lk_a, lk_b = logk.index_select(0, ia), logk.index_select(0, ib)
    xat = xa_a @ tq  # (P, n, D)
    ua = lk_a + 0.5 * (xat * xa_a).sum(-1) - half_logdet_r[:, None]  # (P, n)
    vb = lk_b + 0.5 * ((xa_b @ tq) * xa_b).sum(-1)  # (P, n)
    one = torch.ones_like(ua)[..., None]
    # expo_ij = xat_i . xb_j + ua_i + vb_j as a single matmul of [xat, ua, 1] and [xb, 1, vb]
    left = torch.cat([xat, ua[..., None], one], -1)
    right = torch.cat([xa_b, one, vb[..., None]], -1)
    if w is None:
        q = torch.exp(left @ right.transpose(-1, -2))  # (P, n, n)
        eff_p = ((q @ bb[..., None]).squeeze(-1) * ba).sum(-1)
    elif w.requires_grad:
        eff_p = (torch.exp(left @ right.transpose(-1, -2)) * w).sum((-1, -2))  # (P,)
    else:
        eff_p = _ExpQuadSum.apply(left, right, w)
    eff = torch.einsum("p,pab->ab", eff_p, put)
    if has_var:
        eff = eff + torch.diag(sf2)
    cov = eff - mean[:, None] * mean[None, :]
    cov = 0.5 * (cov + cov.T)
    return mean, cov, cio


class _ExpQuadSum(torch.autograd.Function):
    """sum_ij exp((L R^T)_ij) W_ij per batch, W constant: one saved (P, n, n) tensor and a backward of two
    thin matmuls, instead of autograd's chain through matmul, exp, product and sum (the CUDA and compiled
    paths; on the CPU the whole block runs in `gp_moments_numpy`)."""

    @staticmethod
    def forward(ctx, left, right, w):
        e = torch.bmm(left, right.transpose(-1, -2)).exp_().mul_(w)
        ctx.save_for_backward(left, right, e)
        return e.sum((-1, -2))

    @staticmethod
    def backward(ctx, g):
        left, right, e = ctx.saved_tensors
        gl, gr = torch.bmm(e, right), torch.bmm(e.transpose(-1, -2), left)
        return gl * g[:, None, None], gr * g[:, None, None], None


def gp_moments_reference(
    post: GPPosterior, m: torch.Tensor, s: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The direct implementation (all E x E pairs, nothing cached): the fast path is tested against it
    and `hilo bench pilco` times both."""
    return _gp_moments_eager(
        post.centres, post.beta, post.weights, post.log_ls, post.log_sf2, post.iK is not None, m, s
    )


def _gp_moments_eager(
    x, beta, w, log_ls, log_sf2, has_var: bool, m: torch.Tensor, s: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    d = x.shape[1]
    eye = torch.eye(d, dtype=m.dtype, device=m.device)
    inp = x - m  # (n, D)
    il = torch.exp(-log_ls)  # (E, D)

    # mean and input-output covariance; B = Lambda^-1/2 S Lambda^-1/2 + I is SPD
    i_n = inp[None] * il[:, None, :]  # (E, n, D)
    b = il[:, :, None] * s[None] * il[:, None, :] + eye
    lb_chol = torch.linalg.cholesky(b)
    t = torch.cholesky_solve(i_n.transpose(1, 2), lb_chol).transpose(1, 2)  # (E, n, D) = i_n B^-1
    half_logdet_b = torch.log(torch.diagonal(lb_chol, dim1=-2, dim2=-1)).sum(-1)
    c = torch.exp(log_sf2 - half_logdet_b)
    lb = torch.exp(-0.5 * (i_n * t).sum(-1)) * beta  # (E, n)
    mean = lb.sum(-1) * c
    cio = torch.einsum("end,en->de", t * il[:, None, :], lb) * c  # (D, E)

    # covariance. With dg = Lambda_a^-1 + Lambda_b^-1 and P = dg^1/2 S dg^1/2 + I (SPD):
    # |R| = |P| and R^-1 S = dg^-1/2 (I - P^-1) dg^-1/2, R = S dg + I (Deisenroth 2010, Eq. 2.53)
    il2 = il * il
    dg = il2[:, None, :] + il2[None, :, :]  # (E, E, D)
    sq = torch.sqrt(dg)
    p = sq[..., :, None] * s * sq[..., None, :] + eye
    lp = torch.linalg.cholesky(p)
    pinv = torch.cholesky_solve(eye.expand_as(p), lp)
    tq = (eye - pinv) / (sq[..., :, None] * sq[..., None, :])  # (E, E, D, D), symmetric
    half_logdet_r = torch.log(torch.diagonal(lp, dim1=-2, dim2=-1)).sum(-1)  # (E, E)
    xa = inp[None] * il2[:, None, :]  # (E, n, D): Lambda_a^-1 nu_i
    xat = torch.einsum("and,abdf->abnf", xa, tq)  # (E, E, n, D)
    # exponent: log k_a(x_i, m) + log k_b(x_j, m) + 0.5 z^T R^-1 S z, z = xa_i + xb_j
    logk = log_sf2[:, None] - 0.5 * (inp[None] * xa).sum(-1)  # (E, n)
    ua = logk[:, None, :] + 0.5 * (xat * xa[:, None]).sum(-1) - half_logdet_r[..., None]  # (E, E, n)
    xbt = torch.einsum("bnd,abdf->abnf", xa, tq)
    vb = logk[None, :, :] + 0.5 * (xbt * xa[None]).sum(-1)  # (E, E, n)
    expo = torch.matmul(xat, xa[None].transpose(-1, -2)) + ua[..., :, None] + vb[..., None, :]
    eff = (torch.exp(expo) * w).sum((-1, -2))  # (E, E)
    if has_var:
        eff = eff + torch.diag(torch.exp(log_sf2))
    cov = eff - mean[:, None] * mean[None, :]
    cov = 0.5 * (cov + cov.T)
    return mean, cov, cio


def trig_moments(
    m: torch.Tensor, s: torch.Tensor, a: torch.Tensor, phase: torch.Tensor, amp: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """y_k = amp_k sin(a_k^T x + phase_k) for x ~ N(m, s); a (K, D)."""
    if not (reference() or a.requires_grad or phase.requires_grad or amp.requires_grad):
        return _TrigMoments.apply(m, s, a, phase, amp)
    return _trig_moments(m, s, a, phase, amp)


def _scaled_expm1(xp, lq, c):
    """exp(lq) * expm1(c) for lq + |c| <= 0 (as in the trig blocks: |c_kl| <= (v_k + v_l) / 2 = -lq), without
    overflow: expm1(c) alone overflows past c ~ 709 (an input variance a saturating policy or a long
    horizon's angle reaches) and, times an exp(lq) that underflowed, gave inf, then NaN. PILCO's gSin
    works in this log space too. c >= 0 takes exp(lq + c) (1 - e^-c), c < 0 exp(lq) expm1(c): both
    exact, neither cancels, and the clamp keeps autograd off the branch not taken."""
    cp = xp.clip(c, 0.0, None) if xp is np else torch.clamp(c, min=0.0)
    cn = c - cp  # not a second clamp: at c == 0 both would pass the gradient, doubling it
    return xp.exp(lq + cp) * -xp.expm1(-cp) + xp.exp(lq) * xp.expm1(cn)


def _trig_terms(xp, mu, cc, amp):
    """The pieces of the sine block's covariance: cov = P cos(mu_k - mu_l) - Q cos(mu_k + mu_l) with
    P, Q = amp_k amp_l e^lq (e^{+-c} - 1) / 2 and lq = -(v_k + v_l) / 2, and the factors of the derivative
    in c, amp_k amp_l e^{lq +- c} / 2, all bounded by amp_k amp_l."""
    v = xp.diagonal(cc)
    lq = -0.5 * (v[:, None] + v[None, :])
    half = 0.5 * amp[:, None] * amp[None, :]
    p_, q_ = half * _scaled_expm1(xp, lq, cc), half * _scaled_expm1(xp, lq, -cc)
    ep, em = half * xp.exp(lq + cc), half * xp.exp(lq - cc)
    dm, dp = mu[:, None] - mu[None, :], mu[:, None] + mu[None, :]
    return p_, q_, ep, em, dm, dp


#: Below this largest argument covariance the direct form, expm1(c) times e^lq, is finite (expm1
#: overflows past ~709.78) and is used as it always was, so that results stay the same to the bit
#: (policy searches land in other basins on rounding alone); above it the log-space form.
_EXPM1_SAFE = 700.0


class _TrigMoments(torch.autograd.Function):
    """`_trig_moments` with its gradient with respect to (m, s) written out: one autograd node instead of
    about thirty, for a block called twice per prediction step (angle augmentation and squashing).
    The same code runs on numpy arrays (CPU) or tensors (CUDA): `xp` is the array namespace."""

    @staticmethod
    @np.errstate(all="ignore")  # NaN from a wild line-search step: the optimiser's wall
    def forward(ctx, m, s, a, phase, amp):
        use_np = numpy_backend(m)
        xp = np if use_np else torch
        m, s, a, phase, amp = to_backend((m, s, a, phase, amp), use_np)
        mu = a @ m + phase
        cc = a @ s @ a.T
        big_a = amp * xp.exp(-0.5 * xp.diagonal(cc))
        sin_mu, cos_mu = xp.sin(mu), xp.cos(mu)
        ctx.use_np, ctx.wide = use_np, bool(cc.max() > _EXPM1_SAFE)
        if ctx.wide:
            p_, q_, ep, em, dm, dp = _trig_terms(xp, mu, cc, amp)
            cov = p_ * xp.cos(dm) - q_ * xp.cos(dp)
            cov = 0.5 * (cov + cov.T)
            ctx.saved = (a, cc, big_a, sin_mu, cos_mu, dm, dp, p_, q_, ep, em, cov)
        else:
            dm, dp = mu[:, None] - mu[None, :], mu[:, None] + mu[None, :]
            e1, e2 = xp.expm1(cc), xp.expm1(-cc)
            f = 0.5 * (e1 * xp.cos(dm) - e2 * xp.cos(dp))
            cov = big_a[:, None] * big_a[None, :] * f
            cov = 0.5 * (cov + cov.T)
            ctx.saved = (a, cc, big_a, sin_mu, cos_mu, dm, dp, e1, e2, f)
        return from_backend((big_a * sin_mu, cov, a.T * (big_a * cos_mu)[None, :]), use_np)

    @staticmethod
    @np.errstate(all="ignore")
    def backward(ctx, g_mean, g_cov, g_cio):
        use_np = ctx.use_np
        xp = np if use_np else torch
        a, cc, big_a, sin_mu, cos_mu, dm, dp = ctx.saved[:7]
        # zeros_like: on the array's own device when xp is torch (CUDA)
        g_mean = xp.zeros_like(big_a) if g_mean is None else to_backend((g_mean,), use_np)[0]
        g_cov = xp.zeros_like(cc) if g_cov is None else to_backend((g_cov,), use_np)[0]
        g_cio = xp.zeros_like(a.T) if g_cio is None else to_backend((g_cio,), use_np)[0]
        h = (g_cio * a.T).sum(0)  # (K,): sum_d gI_dk a_kd
        g_mu = g_mean * big_a * cos_mu - h * big_a * sin_mu
        gs = 0.5 * (g_cov + g_cov.T)
        s_dm, s_dp = xp.sin(dm), xp.sin(dp)
        if ctx.wide:
            p_, q_, ep, em, cov = ctx.saved[7:]
            # the covariance in c_kl itself, and in mu_k (row) and mu_l (column)
            g_cc = gs * (ep * xp.cos(dm) + em * xp.cos(dp))
            g_mu = g_mu + (gs * (-p_ * s_dm + q_ * s_dp)).sum(1) + (gs * (p_ * s_dm + q_ * s_dp)).sum(0)
            # ... and in v_k = c_kk through the factor e^{-v_k / 2} that the mean, the input-output
            # covariance and every covariance of row or column k carry: d/dv_k = -1/2 of what carries it
            carried = (g_mean * sin_mu + h * cos_mu) * big_a + 2.0 * (gs * cov).sum(1)
            g_cc = g_cc + xp.diag(-0.5 * carried)
        else:
            e1, e2, f = ctx.saved[7:]
            g_a = g_mean * sin_mu + h * cos_mu
            aa = big_a[:, None] * big_a[None, :]
            g_a = g_a + 2.0 * (gs * f * big_a[None, :]).sum(1)
            g_f = gs * aa
            g_cc = g_f * 0.5 * ((e1 + 1.0) * xp.cos(dm) + (e2 + 1.0) * xp.cos(dp))
            # dF/dmu_k (row) and dF/dmu_l (column)
            d_row = 0.5 * (-e1 * s_dm + e2 * s_dp)
            d_col = 0.5 * (e1 * s_dm + e2 * s_dp)
            g_mu = g_mu + (g_f * d_row).sum(1) + (g_f * d_col).sum(0)
            g_cc = g_cc + xp.diag(-0.5 * g_a * big_a)
        return *from_backend((a.T @ g_mu, a.T @ g_cc @ a), use_np), None, None, None


def _trig_moments(
    m: torch.Tensor, s: torch.Tensor, a: torch.Tensor, phase: torch.Tensor, amp: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    mu = a @ m + phase
    a_s = a @ s
    cc = a_s @ a.T  # (K, K) cov of the arguments
    v = torch.diagonal(cc)
    ex = torch.exp(-0.5 * v)
    mean = amp * ex * torch.sin(mu)
    # E[sin p sin q] - E sin p E sin q = 0.5 e_p e_q [(e^c - 1) cos(p - q) - (e^-c - 1) cos(p + q)]
    if bool(cc.detach().max() > _EXPM1_SAFE):
        p_, q_, _, _, dm, dp = _trig_terms(torch, mu, cc, amp)
        cov = p_ * torch.cos(dm) - q_ * torch.cos(dp)
    else:
        cov = (0.5 * (amp * ex)[:, None] * (amp * ex)[None, :]) * (
            torch.expm1(cc) * torch.cos(mu[:, None] - mu[None, :])
            - torch.expm1(-cc) * torch.cos(mu[:, None] + mu[None, :])
        )
    cov = 0.5 * (cov + cov.T)
    cio = a.T * (amp * ex * torch.cos(mu))[None, :]  # Stein: cov[x, y] = S E[dy/dx]
    return mean, cov, cio


def angle_augmentation(n_angles: int, dtype=torch.float64, device=None):
    """(A, phase, amp) producing [sin th_1, cos th_1, sin th_2, cos th_2, ...] of the angle sub-vector."""
    a = torch.zeros(2 * n_angles, n_angles, dtype=dtype, device=device)
    phase = torch.zeros(2 * n_angles, dtype=dtype, device=device)
    for k in range(n_angles):
        a[2 * k, k] = 1.0
        a[2 * k + 1, k] = 1.0
        phase[2 * k + 1] = math.pi / 2  # cos th = sin(th + pi/2)
    return a, phase, torch.ones(2 * n_angles, dtype=dtype, device=device)


def augment_np(x, angle_idx):
    """Deterministic counterpart of the augmentation, numpy in and out: [x, sin/cos of angles]."""
    import numpy as np

    x = np.asarray(x, dtype=np.float64)
    th = x[..., list(angle_idx)]
    sc = np.stack([np.sin(th), np.cos(th)], axis=-1).reshape(*th.shape[:-1], 2 * len(angle_idx))
    return np.concatenate([x, sc], axis=-1)
