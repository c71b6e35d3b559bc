"""GP moment matching under a Gaussian input with its gradient written out by hand, computed in numpy:
the CPU path of `moment_matching.gp_moments` for the two GPs of the policy search.

- the dynamics GP: posterior fixed (factorised once per fit), gradient with respect to the input's
  mean m and covariance S only;
- the RBF policy (a deterministic RBF network, no model variance): gradient with respect to m, S and
  the network's centres, weights beta, log length-scales and log signal variance as well.

Each call is one autograd node instead of about a hundred, and numpy's overhead per small op is a
fraction of torch's (the blocks' matrices are at most n x n with n a few hundred, D and E a handful).
`hilo bench pilco` times it against the same moments through autograd (`autograd_implementation`):
on a 2-core AMD EPYC, one thread, a pendulum objective+gradient (horizon 40, 30 basis functions, 200
transitions) took 0.161 s against 0.286 s, an assist one 0.177 s against 0.347 s. Values
and gradients match the autograd implementation (`moment_matching._gp_moments_eager`) to rounding;
tests check both, and against finite differences.

Notation (Deisenroth 2010, Sec. 2.3): nu_i = x_i - m; Lambda_a = diag(l_a^2), iota_a = l_a^-2; per output
a, R_a = (S + Lambda_a)^-1, r_i = R_a nu_i, q_ai = exp(-0.5 nu_i^T r_i), c_a = sf2_a |I + S Lambda_a^-1|^-1/2,
w_ai = c_a beta_ai q_ai, so that mean_a = sum_i w_ai and S^-1 cov[x, f_a] = sum_i w_ai r_i. Per output
pair p = (a, b): dg = iota_a + iota_b, M = S diag(dg) + I, T = M^-1 S, z_ij = iota_a nu_i + iota_b nu_j,
Q_ij = k_a(x_i, m) k_b(x_j, m) |M|^-1/2 exp(0.5 z_ij^T T z_ij), and E[f_a f_b] = sum_ij W_ij Q_ij with
W = beta_a beta_b^T - delta_ab iK_a (+ sf2_a for a = b; an RBF network has no iK and no sf2 term).
The derivatives used in `backward`:
- log w_ai: d/dm = r_i, d/dS = 0.5 (r_i r_i^T - R_a), d/dlog l_ad = 1 - l_ad^2 R_a,dd + l_ad^2 r_id^2;
  r_i: d/dm = -R_a, dr_i = -R_a dS r_i, dr_i = -R_a dLambda_a r_i;
- log Q_ij: d/dm = M^-T z_ij, d/dS = 0.5 (y_ij y_ij^T - dg M^-1) with y_ij = M^-T z_ij (from
  dT = M^-1 dS M^-T and d log|M| = tr(dg M^-1 dS)); d/dnu_i = -iota_a nu_i + iota_a T z_ij;
  d/diota_ad = -0.5 nu_id^2 + nu_id (T z_ij)_d - 0.5 T_dd - 0.5 (T z_ij)_d^2 (the last two terms through
  dg, so they count for both outputs of the pair). With P = dg^1/2 S dg^1/2 + I (SPD),
  M^-T = dg^1/2 P^-1 dg^-1/2 and dg M^-1 = dg^1/2 P^-1 dg^1/2: one inverse per pair."""

from __future__ import annotations

import numpy as np
import torch

from .implementation import to_backend
from .kernels import CholeskyError


def fixed_weights(post) -> np.ndarray:
    """W over the output pairs a <= b (P, n, n) of a fixed posterior, cached on it: computed once per fit."""
    cache = post.__dict__.setdefault("_mm_static", {})
    if "w_np" not in cache:
        ia, ib = np.triu_indices(post.beta.shape[0])
        cache["w_np"] = np.ascontiguousarray(post.weights.detach().cpu().numpy()[ia, ib])
    return cache["w_np"]


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def _spd_inverse_logdet(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse and log-determinant of a batch of SPD matrices by Cholesky: a matrix that is not positive
    definite (an input covariance gone bad during a line search) raises CholeskyError, as the autograd
    path's torch.linalg.cholesky does, and the optimiser treats it as a wall."""
    try:
        lc = np.linalg.cholesky(a)
    except np.linalg.LinAlgError as e:
        raise CholeskyError(f"moment matching: input covariance not positive definite ({e})") from None
    li = np.linalg.inv(lc)
    return np.swapaxes(li, -1, -2) @ li, 2.0 * np.log(np.diagonal(lc, axis1=-2, axis2=-1)).sum(-1)


class GPMomentsNumpy(torch.autograd.Function):
    """(m, s, centres, beta, log_ls, log_sf2, w) -> (mean (E,), cov (E, E), S^-1 cov[x, f] (D, E)).

    w: the fixed posterior's W over pairs (`fixed_weights`; its centres, beta and hyperparameters then
    get no gradient), or None for an RBF network (W = beta_a beta_b^T, gradients for all inputs)."""

    @staticmethod
    @np.errstate(all="ignore")  # a NaN from a wild line-search step is the optimiser's wall, not a warning
    def forward(ctx, m, s, centres, beta, log_ls, log_sf2, w):
        if w is not None and any(ctx.needs_input_grad[2:6]):
            raise NotImplementedError(
                "posterior gradients of a GP with model variance: use the autograd path"
            )
        mn, sn, x, bt, lls, lsf2 = to_backend((m, s, centres, beta, log_ls, log_sf2), use_np=True)
        e, d = bt.shape[0], mn.shape[0]
        ia, ib = np.triu_indices(e)
        eye = np.eye(d)
        il2 = np.exp(-2.0 * lls)  # (E, D): iota
        il = np.exp(-lls)
        nu = x - mn  # (n, D)

        # mean and input-output covariance: R_a = iL (iL S iL + I)^-1 iL, with iL S iL + I well conditioned
        b = il[:, :, None] * sn[None] * il[:, None, :] + eye
        b_inv, logdet_b = _spd_inverse_logdet(b)
        rmat = _sym(il[:, :, None] * b_inv * il[:, None, :])  # (E, D, D)
        r = nu[None] @ rmat  # (E, n, D)
        c = np.exp(lsf2 - 0.5 * logdet_b)
        qm = np.exp(-0.5 * np.einsum("nd,end->en", nu, r))  # (E, n)
        wgt = c[:, None] * bt * qm
        mean = wgt.sum(1)
        cio = np.einsum("en,end->de", wgt, r)  # (D, E)

        # covariance over the output pairs p = (a, b), a <= b
        dg = il2[ia] + il2[ib]  # (P, D)
        sq = np.sqrt(dg)
        pm = sq[:, :, None] * sn[None] * sq[:, None, :] + eye
        pinv, logdet_p = _spd_inverse_logdet(pm)
        tq = (eye - pinv) / (sq[:, :, None] * sq[:, None, :])  # T = M^-1 S, symmetric
        xa = nu[None] * il2[:, None, :]  # (E, n, D): iota_a nu_i
        logk = lsf2[:, None] - 0.5 * np.einsum("nd,end->en", nu, xa)  # (E, n): log k_a(x_i, m)
        xa_a, xa_b = xa[ia], xa[ib]  # (P, n, D)
        ta, tb = xa_a @ tq, xa_b @ tq
        ua = logk[ia] + 0.5 * (ta * xa_a).sum(-1) - 0.5 * logdet_p[:, None]
        vb = logk[ib] + 0.5 * (tb * xa_b).sum(-1)
        # exponent_ij = ta_i . xb_j + ua_i + vb_j, as one product of [ta, ua, 1] and [xb, 1, vb]; exp in
        # torch (~2.3 ns per float64 here against numpy's ~5.8), in place; then reduced at once to the
        # thin sums the backward needs, so that a rollout holds nothing n x n per step (40 such arrays
        # held for the backward page-faulted on every fresh allocation and missed the cache)
        one = np.ones(ua.shape + (1,))
        left = torch.from_numpy(np.concatenate([ta, ua[..., None], one], -1))
        right = torch.from_numpy(np.concatenate([xa_b, one, vb[..., None]], -1))
        qt = torch.bmm(left, right.transpose(1, 2)).exp_()  # Q
        q = qt.numpy()  # the thin products below: numpy's measured 2-3x torch's on a (P, n, n) operand
        post_grad = any(ctx.needs_input_grad[2:6])
        if post_grad:  # the RBF network's beta gradient needs Q itself
            qb_b = (q @ bt[ib][:, :, None])[..., 0]  # (P, n): Q beta_b
            qb_a = (np.swapaxes(q, 1, 2) @ bt[ia][:, :, None])[..., 0]
        qt *= torch.from_numpy(bt[ia][:, :, None] * bt[ib][:, None, :] if w is None else w)  # W_ij Q_ij
        eb1 = q @ np.concatenate([xa_b, one], -1)  # (P, n, D + 1): [sum_j E_ij xb_j, row sums]
        eb, rs = eb1[..., :-1], eb1[..., -1]
        eff_p = rs.sum(1)
        if any(ctx.needs_input_grad):
            ea1 = np.swapaxes(q, 1, 2) @ np.concatenate([xa_a, one], -1)  # [sum_i E_ij xa_i, column sums]
            ea, cs = ea1[..., :-1], ea1[..., -1]
        else:
            ea = cs = None
        del qt, q
        eff = np.zeros((e, e))
        eff[ia, ib] = eff_p
        eff[ib, ia] = eff_p
        if w is not None:
            eff += np.diag(np.exp(lsf2))  # the GP's own variance (W carries its -iK term)
        cov = _sym(eff - mean[:, None] * mean[None, :])

        ctx.saved = (nu, il2, rmat, r, qm, c, wgt, mean, cio, ia, ib, sq, pinv, tq, xa_a, xa_b, ta, tb, eb, ea, rs,
                     cs, eff_p, bt, lsf2, qb_a if post_grad else None, qb_b if post_grad else None)  # fmt: skip
        return torch.from_numpy(mean), torch.from_numpy(cov), torch.from_numpy(cio)

    @staticmethod
    @np.errstate(all="ignore")
    def backward(ctx, g_mean, g_cov, g_cio):
        (nu, il2, rmat, r, qm, c, wgt, mean, cio, ia, ib, sq, pinv, tq, xa_a, xa_b, ta, tb, eb, ea, rs, cs, eff_p,
         bt, lsf2, qb_a, qb_b) = ctx.saved  # fmt: skip
        e, d = bt.shape[0], nu.shape[1]
        gm = np.zeros(e) if g_mean is None else g_mean.numpy()
        gc = np.zeros((d, e)) if g_cio is None else g_cio.numpy()
        gs = np.zeros((e, e)) if g_cov is None else _sym(g_cov.numpy())
        gm = gm - 2.0 * gs @ mean  # cov = eff - mean mean^T
        g_p = gs[ia, ib] * np.where(ia == ib, 1.0, 2.0)  # an off-diagonal pair sits at (a, b) and (b, a)
        post_grad = any(ctx.needs_input_grad[2:6])

        # mean and input-output covariance: L = sum_i w_ai h_ai, h_ai = gm_a + gc_a . r_i
        h = gm[:, None] + np.einsum("de,end->en", gc, r)  # (E, n)
        a = h * wgt
        a_sum = a.sum(1)
        rgc = np.einsum("edf,fe->ed", rmat, gc)  # R_a gc_a
        g_m = (np.einsum("en,end->d", a, r)) - (rgc * mean[:, None]).sum(0)
        g_s = 0.5 * (np.swapaxes(r, 1, 2) @ (a[:, :, None] * r)).sum(0) - 0.5 * np.einsum(
            "e,edf->df", a_sum, rmat
        )
        g_s -= _sym(np.einsum("ed,fe->df", rgc, cio))

        # covariance pairs: L = sum_p g_p sum_ij W_ij Q_ij
        mt = sq[:, :, None] * pinv / sq[:, None, :]  # M^-T
        zsum = np.einsum("pnd,pn->pd", xa_a, rs) + np.einsum("pnd,pn->pd", xa_b, cs)
        g_m += np.einsum("p,pdf,pf->d", g_p, mt, zsum)
        cross = np.swapaxes(xa_a, 1, 2) @ eb  # (P, D, D)
        zz = np.swapaxes(xa_a, 1, 2) @ (rs[:, :, None] * xa_a) + np.swapaxes(xa_b, 1, 2) @ (
            cs[:, :, None] * xa_b
        )
        zz += cross + np.swapaxes(cross, 1, 2)
        yy = mt @ zz @ np.swapaxes(mt, 1, 2)
        dgm = sq[:, :, None] * pinv * sq[:, None, :]  # dg M^-1
        g_s += np.einsum("p,pdf->df", g_p, 0.5 * yy - 0.5 * eff_p[:, None, None] * dgm)
        grads = [torch.from_numpy(g_m), torch.from_numpy(_sym(g_s)), None, None, None, None, None]
        if not post_grad:
            return tuple(grads)

        # the RBF network's own parameters
        ls2 = 1.0 / il2  # l^2
        g_x = -(a[:, :, None] * r - wgt[:, :, None] * rgc[:, None, :]).sum(0)  # (n, D): nu_i = x_i - m
        g_beta = c[:, None] * qm * h
        g_ll = (a_sum[:, None] * (1.0 - ls2 * np.diagonal(rmat, axis1=1, axis2=2)) + ls2 * np.einsum("en,end->ed", a, r * r)
                - 2.0 * ls2 * rgc * cio.T)  # fmt: skip
        g_lsf2 = a_sum.copy()
        g_iota = np.zeros_like(il2)
        for p in range(len(ia)):
            ka, kb, gp = ia[p], ib[p], g_p[p]
            if gp == 0.0:
                continue
            ta_p, tb_p = ta[p], tb[p]
            ia_t, ib_t = il2[ka][:, None] * tq[p], il2[kb][:, None] * tq[p]  # iota T
            g_x += gp * ((rs[p][:, None] * xa_a[p]) @ (ia_t - np.eye(d)).T + eb[p] @ ia_t.T)
            g_x += gp * ((cs[p][:, None] * xa_b[p]) @ (ib_t - np.eye(d)).T + ea[p] @ ib_t.T)
            g_beta[ka] += gp * qb_b[p]
            g_beta[kb] += gp * qb_a[p]
            etb, eta = eb[p] @ tq[p], ea[p] @ tq[p]  # sum_j E_ij (T iota_b nu_j), sum_i E_ij (T iota_a nu_i)
            shared = -0.5 * eff_p[p] * np.diagonal(tq[p]) - 0.5 * (
                (rs[p][:, None] * ta_p * ta_p).sum(0) + (cs[p][:, None] * tb_p * tb_p).sum(0) + 2.0 * (ta_p * etb).sum(0)
            )  # fmt: skip
            g_iota[ka] += gp * (
                (-0.5 * rs[p][:, None] * nu * nu + nu * (rs[p][:, None] * ta_p + etb)).sum(0) + shared
            )
            g_iota[kb] += gp * (
                (-0.5 * cs[p][:, None] * nu * nu + nu * (cs[p][:, None] * tb_p + eta)).sum(0) + shared
            )
            g_lsf2[ka] += gp * eff_p[p]
            g_lsf2[kb] += gp * eff_p[p]
        g_ll += g_iota * (-2.0 * il2)
        grads[2:6] = [torch.from_numpy(g) for g in (g_x, g_beta, g_ll, g_lsf2)]
        return tuple(grads)
