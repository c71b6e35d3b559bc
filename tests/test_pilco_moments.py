"""Every moment-matching block, and the prediction's angle augmentation and one-step update built from
them, against Monte Carlo (1e5 samples, fixed seed): means within 1 % and covariances within 3 % of the
block's scale; outputs symmetric PSD."""

from __future__ import annotations

import math

import pytest
import torch

from hilo.models.pilco import ExactGP, GPTrainConfig, LinearPolicy, RBFPolicy, SparseGP, SparseGPConfig
from hilo.models.pilco.cost import SaturatingCost
from hilo.models.pilco.kernels import exact_posterior
from hilo.models.pilco.moment_matching import angle_augmentation, gp_moments, trig_moments
from hilo.models.pilco.prediction import StateSpec, augment, step

D64 = torch.float64


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small dense ops: one thread is much faster than two on a shared 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


N_MC = 100_000


def _gauss(d, seed, spread=0.5):
    g = torch.Generator().manual_seed(seed)
    m = torch.randn(d, generator=g, dtype=D64) * 0.3
    a = torch.randn(d, d, generator=g, dtype=D64) * spread
    s = a @ a.T / d + 0.05 * torch.eye(d, dtype=D64)
    return m, s


def _samples(m, s, seed=1):
    g = torch.Generator().manual_seed(seed)
    return m + torch.randn(N_MC, m.shape[0], generator=g, dtype=D64) @ torch.linalg.cholesky(s).T


def _check(m, s, mean, cov, c, x, y, extra_var=None):
    """Compare (mean, cov, S C) with the MC estimates from samples x -> y (+ independent output var)."""
    m, s, mean, cov, c, x, y = (t.detach() for t in (m, s, mean, cov, c, x, y))  # values only
    extra_var = None if extra_var is None else extra_var.detach()
    mean_mc = y.mean(0)
    yc = y - mean_mc
    cov_mc = yc.T @ yc / (N_MC - 1)
    if extra_var is not None:
        cov_mc = cov_mc + torch.diag(extra_var.mean(0))
    cio_mc = (x - x.mean(0)).T @ yc / (N_MC - 1)
    sd_out = torch.sqrt(torch.diagonal(cov_mc))
    mean_scale = max(float(mean_mc.abs().max()), float(sd_out.max()))
    cov_scale = float(cov_mc.abs().max())
    cio_scale = float((torch.sqrt(torch.diagonal(s))[:, None] * sd_out[None]).max())
    assert (mean - mean_mc).abs().max() <= 0.01 * mean_scale, (mean, mean_mc)
    assert (cov - cov_mc).abs().max() <= 0.03 * cov_scale, (cov, cov_mc)
    assert (s @ c - cio_mc).abs().max() <= 0.03 * cio_scale, (s @ c, cio_mc)
    assert torch.allclose(cov, cov.T, atol=1e-12)
    assert torch.linalg.eigvalsh(cov).min() >= -1e-10


def _check_joint(mean, cov, y, extra_var=None):
    """The full mean and covariance of y (N, K) against MC, cross blocks included (+ independent var)."""
    mean, cov = mean.detach(), cov.detach()
    mean_mc = y.mean(0)
    yc = y - mean_mc
    cov_mc = yc.T @ yc / (N_MC - 1)
    if extra_var is not None:
        cov_mc = cov_mc + torch.diag(extra_var.mean(0))
    mean_scale = max(float(mean_mc.abs().max()), float(torch.sqrt(torch.diagonal(cov_mc)).max()))
    cov_scale = float(cov_mc.abs().max())
    assert (mean - mean_mc).abs().max() <= 0.01 * mean_scale, (mean, mean_mc)
    assert (cov - cov_mc).abs().max() <= 0.03 * cov_scale, (cov, cov_mc)
    assert torch.allclose(cov, cov.T, atol=1e-12)
    assert torch.linalg.eigvalsh(cov).min() >= -1e-10


def _data(n, d, e, seed):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, d, generator=g, dtype=D64)
    w = torch.randn(d, e, generator=g, dtype=D64)
    y = torch.sin(x @ w) + 0.3 * torch.cos(2 * x[:, :1]) + 0.05 * torch.randn(n, e, generator=g, dtype=D64)
    return x, y


@pytest.fixture(scope="module")
def exact_post():
    x, y = _data(60, 3, 2, 0)
    return ExactGP(GPTrainConfig(restarts=1, max_iter=60)).fit(x, y).posterior()


@pytest.fixture(scope="module")
def fitc_post():
    x, y = _data(150, 3, 2, 3)
    return SparseGP(SparseGPConfig(n_inducing=20, restarts=1, max_iter=60)).fit(x, y).posterior()


@pytest.mark.parametrize("which", ["exact", "fitc"])
def test_gp_moments_vs_monte_carlo(which, exact_post, fitc_post):
    post = exact_post if which == "exact" else fitc_post
    m, s = _gauss(3, 5, spread=1.0)
    mean, cov, c = gp_moments(post, m, s)
    x = _samples(m, s)
    mu, var = post.mean_var(x)
    _check(m, s, mean, cov, c, x, mu, extra_var=var)


def test_rbf_network_moments_vs_monte_carlo():
    g = torch.Generator().manual_seed(2)
    pol = RBFPolicy(torch.randn(12, 3, generator=g, dtype=D64), torch.randn(12, 2, generator=g, dtype=D64),
                    torch.zeros(2, 3, dtype=D64) - 0.2 * torch.arange(3, dtype=D64), torch.tensor([2.0, 1.0]))  # fmt: skip
    with torch.no_grad():
        post = pol.posterior()
    m, s = _gauss(3, 7, spread=1.0)
    mean, cov, c = gp_moments(post, m, s)  # the pre-squash RBF network (deterministic: no model variance)
    x = _samples(m, s)
    pre, var = post.mean_var(x)
    assert float(var.abs().max()) == 0.0
    _check(m, s, mean, cov, c, x, pre)


def test_sine_squash_and_linear_policy_vs_monte_carlo():
    m, s = _gauss(2, 11, spread=1.5)
    amp = torch.tensor([2.0, 10.0], dtype=D64)
    mean, cov, c = trig_moments(m, s, torch.eye(2, dtype=D64), torch.zeros(2, dtype=D64), amp)
    x = _samples(m, s)
    _check(m, s, mean, cov, c, x, amp * torch.sin(x))
    # a squashed linear policy is exact under a Gaussian input
    pol = LinearPolicy(torch.tensor([[0.7, -1.2, 0.3]], dtype=D64), torch.tensor([0.2], dtype=D64), [3.0])
    m3, s3 = _gauss(3, 12, spread=1.0)
    mean, cov, c = pol.moments(m3, s3)
    x3 = _samples(m3, s3)
    with torch.no_grad():
        _check(m3, s3, mean.detach(), cov.detach(), c.detach(), x3, pol(x3))


@pytest.mark.parametrize("reference_path", [False, True])
def test_sine_squash_of_a_very_wide_input_stays_finite(reference_path):
    """A saturating policy's pre-squash variance past ~709 (or a long horizon's angle variance):
    expm1 overflowed, and the covariance came out inf, then NaN (a wall to the optimiser, and a warm
    start there raised). The squashed output of a wide input is amp^2 / 2 in variance, zero in mean."""
    from hilo.models.pilco.implementation import reference_implementation

    amp = torch.tensor([10.0, 3.0], dtype=D64)
    a, ph = torch.tensor([[1.0, 0.0], [0.6, 0.8]], dtype=D64), torch.tensor([0.3, -0.2], dtype=D64)
    for var in (720.0, 2000.0):
        m = torch.tensor([1.0, -2.0], dtype=D64, requires_grad=True)
        s = (var * torch.tensor([[1.0, 0.3], [0.3, 1.0]], dtype=D64)).requires_grad_(True)
        if reference_path:
            with reference_implementation():
                mean, cov, c = trig_moments(m, s, a, ph, amp)
        else:
            mean, cov, c = trig_moments(m, s, a, ph, amp)
        assert torch.isfinite(cov).all() and torch.isfinite(mean).all() and torch.isfinite(c).all()
        assert torch.allclose(torch.diagonal(cov), amp**2 / 2, rtol=1e-6)
        (cov.sum() + mean.sum() + c.sum()).backward()
        assert torch.isfinite(m.grad).all() and torch.isfinite(s.grad).all()


@pytest.mark.parametrize("reference_path", [False, True])
def test_the_log_space_sine_block_agrees_with_the_direct_form(reference_path, monkeypatch):
    """Below the overflow the direct form runs (results the same to the bit as before it); the
    log-space form it hands over to past it agrees with it, values and gradients, where both hold:
    for correlated arguments and for independent ones (exact zeros in their covariance, as the
    policy's squashing of a diagonal input has: two clamps at c == 0 doubled the autograd path's
    gradient there)."""
    from hilo.models.pilco import moment_matching as mm
    from hilo.models.pilco.implementation import reference_implementation

    mixed = torch.tensor([[1.0, 0.0], [0.6, 0.8], [-0.3, 1.1]], dtype=D64)
    cases = [
        (mixed, torch.tensor([[0.8, 0.2], [0.2, 0.5]], dtype=D64)),
        (mixed, torch.diag(torch.tensor([0.8, 0.5], dtype=D64))),
        (torch.eye(2, dtype=D64), torch.diag(torch.tensor([0.8, 0.5], dtype=D64))),
    ]

    def run(a, s0):
        k = a.shape[0]
        amp, ph = torch.linspace(10.0, 1.0, k, dtype=D64), torch.linspace(0.3, 1.0, k, dtype=D64)
        m = torch.tensor([0.4, -0.7], dtype=D64, requires_grad=True)
        s = s0.clone().requires_grad_(True)
        if reference_path:
            with reference_implementation():
                out = trig_moments(m, s, a, ph, amp)
        else:
            out = trig_moments(m, s, a, ph, amp)
        w = torch.arange(1.0, 1.0 + out[1].numel(), dtype=D64).reshape(out[1].shape)
        (out[0].sum() + (w * out[1]).sum() + out[2].sum() ** 2).backward()
        return [o.detach() for o in out] + [m.grad, s.grad]

    direct = [run(a, c) for a, c in cases]
    monkeypatch.setattr(mm, "_EXPM1_SAFE", -1.0)  # the log-space form throughout
    wide = [run(a, c) for a, c in cases]
    for d, w in zip(direct, wide, strict=True):
        for x, y in zip(d, w, strict=True):
            assert torch.allclose(x, y, rtol=1e-10, atol=1e-12), (x, y)


def test_angle_augmentation_vs_monte_carlo():
    m, s = _gauss(2, 13, spread=1.2)
    a, ph, amp = angle_augmentation(2)
    mean, cov, c = trig_moments(m, s, a, ph, amp)
    x = _samples(m, s)
    y = torch.stack([torch.sin(x[:, 0]), torch.cos(x[:, 0]), torch.sin(x[:, 1]), torch.cos(x[:, 1])], 1)
    _check(m, s, mean, cov, c, x, y)


def test_expected_saturating_cost_vs_monte_carlo():
    m, s = _gauss(3, 17, spread=0.8)
    w = torch.tensor([[2.0, 0.3, 0.0], [0.3, 1.0, 0.0], [0.0, 0.0, 0.5]], dtype=D64)
    cost = SaturatingCost([0.5, -0.2, 0.1], w.numpy())
    ec = cost.expected(m, s)
    x = _samples(m, s)
    mc = torch.as_tensor(cost.value_np(x.numpy()))
    assert abs(float(ec) - float(mc.mean())) <= 0.01 * float(mc.abs().max())
    # its variance within 3 % of the MC variance (the block's scale), non-negative
    vc, vmc = float(cost.variance(m, s)), float(mc.var())
    assert vc >= 0.0 and abs(vc - vmc) <= 0.03 * vmc, (vc, vmc)


def test_saturating_cost_mean_and_variance_1d_against_quadrature():
    """1-D: E[c] and var[c] of the closed forms against numerical integration over the Gaussian, to 1e-8."""
    from scipy import integrate

    for mu, var, w, z in ((0.3, 0.2, 2.0, -0.1), (1.5, 0.05, 0.7, 0.0), (0.0, 1.3, 4.0, 0.2)):
        cost = SaturatingCost([z], [[w]])
        m, s = torch.tensor([mu], dtype=D64), torch.tensor([[var]], dtype=D64)
        sd = math.sqrt(var)

        def moment(k, sd=sd, mu=mu, w=w, z=z):
            def f(x):
                c = 1.0 - math.exp(-0.5 * w * (x - z) ** 2)
                return c**k * math.exp(-0.5 * ((x - mu) / sd) ** 2) / (sd * math.sqrt(2 * math.pi))

            return integrate.quad(f, mu - 12 * sd, mu + 12 * sd, epsabs=1e-13, epsrel=1e-12)[0]

        e1, e2 = moment(1), moment(2)
        assert abs(float(cost.expected(m, s)) - e1) <= 1e-8
        assert abs(float(cost.variance(m, s)) - (e2 - e1 * e1)) <= 1e-8


def test_1d_closed_forms():
    xi = torch.tensor([[-0.7], [0.2], [1.1]], dtype=D64)
    beta = torch.tensor([[0.5, -1.2, 0.8]], dtype=D64)
    ik = torch.tensor([[[0.9, 0.1, 0.0], [0.1, 0.7, 0.2], [0.0, 0.2, 0.8]]], dtype=D64)
    ll, lsf2 = torch.tensor([[math.log(0.8)]], dtype=D64), torch.tensor([math.log(1.7)], dtype=D64)
    from hilo.models.pilco.kernels import GPPosterior

    post = GPPosterior(xi, beta, ik, ll, lsf2)
    mu, sv = 0.3, 0.45
    mean, cov, c = gp_moments(post, torch.tensor([mu], dtype=D64), torch.tensor([[sv]], dtype=D64))
    l2, sf2, x = 0.64, 1.7, xi[:, 0]
    q = sf2 / math.sqrt(1 + sv / l2) * torch.exp(-0.5 * (x - mu) ** 2 / (sv + l2))
    assert abs(float(mean[0]) - float(beta[0] @ q)) < 1e-8
    cio = (beta[0] * q * sv * (x - mu) / (sv + l2)).sum()
    assert abs(float(sv * c[0, 0]) - float(cio)) < 1e-8
    xbar = 0.5 * (x[:, None] + x[None, :])
    ekk = (
        sf2**2
        / math.sqrt(1 + 2 * sv / l2)
        * torch.exp(-((x[:, None] - x[None, :]) ** 2) / (4 * l2))
        * torch.exp(-((mu - xbar) ** 2) / (2 * sv + l2))
    )
    var = beta[0] @ ekk @ beta[0] + sf2 - (ik[0] * ekk).sum() - float(beta[0] @ q) ** 2
    assert abs(float(cov[0, 0]) - float(var)) < 1e-8

    m1, s1 = torch.tensor([0.4], dtype=D64), torch.tensor([[0.3]], dtype=D64)
    mt, vt, ct = trig_moments(
        m1, s1, torch.ones(1, 1, dtype=D64), torch.zeros(1, dtype=D64), torch.ones(1, dtype=D64)
    )
    assert abs(float(mt[0]) - math.exp(-0.15) * math.sin(0.4)) < 1e-12
    v_ref = 0.5 * (1 - math.exp(-0.6) * math.cos(0.8)) - math.exp(-0.3) * math.sin(0.4) ** 2
    assert abs(float(vt[0, 0]) - v_ref) < 1e-12
    assert abs(float(ct[0, 0]) - math.exp(-0.15) * math.cos(0.4)) < 1e-12

    cost = SaturatingCost([0.1], [[2.5]])
    ec = float(cost.expected(m1, s1))
    ref = 1 - (1 + 0.3 * 2.5) ** -0.5 * math.exp(-0.5 * 2.5 * 0.3**2 / (1 + 0.3 * 2.5))
    assert abs(ec - ref) < 1e-12


def test_fitc_with_inducing_at_data_equals_exact_gp():
    from hilo.models.pilco.kernels import exact_posterior
    from hilo.models.pilco.sparse import fitc_posterior

    x, y = _data(30, 2, 2, 9)
    ll = torch.zeros(2, 2, dtype=D64)
    lsf2 = torch.zeros(2, dtype=D64)
    lsn2 = torch.full((2,), -4.0, dtype=D64)
    ex = exact_posterior(x, y, ll, lsf2, lsn2)
    sp = fitc_posterior(x, y, x.clone(), ll, lsf2, lsn2)
    xt = torch.randn(20, 2, generator=torch.Generator().manual_seed(0), dtype=D64)
    (m1, v1), (m2, v2) = ex.mean_var(xt), sp.mean_var(xt)
    assert torch.allclose(m1, m2, atol=1e-6) and torch.allclose(v1, v2, atol=1e-6)


@pytest.mark.parametrize("angle_idx", [(1,), (2, 0)])
def test_augment_vs_monte_carlo(angle_idx):
    """z = [x, sin th_1, cos th_1, ...]: its whole joint Gaussian, the cross blocks cov[x, sin/cos] too."""
    spec = StateSpec(3, angle_idx=angle_idx)
    m, s = _gauss(3, 19, spread=1.2)
    mz, sz = augment(spec, m, s)
    assert mz.shape == (spec.aug_dim,) and sz.shape == (spec.aug_dim, spec.aug_dim)
    x = _samples(m, s)
    th = x[:, list(angle_idx)]
    z = torch.cat([x, torch.stack([torch.sin(th), torch.cos(th)], -1).reshape(N_MC, -1)], 1)
    _check_joint(mz, sz, z)


class _UnsquashedLinear:
    """u = W x + b without the sine: (x, u) stays jointly Gaussian, so one prediction step's GP moment
    matching is exact and the step can be held to Monte Carlo."""

    def __init__(self, w, b):
        self.w, self.b = w, b

    def moments(self, m, s, post=None):
        return self.w @ m + self.b, self.w @ s @ self.w.T, self.w.T

    def __call__(self, x):
        return x @ self.w.T + self.b


def test_prediction_step_vs_monte_carlo():
    """x -> u = pi(x) -> delta ~ GP(x, u) -> x' = x + delta: mean and covariance of x' (which needs
    cov[x, delta], large here: the dynamics pull x back towards 0)."""
    g = torch.Generator().manual_seed(21)
    xu = torch.cat([2.0 * torch.rand(40, 2, generator=g, dtype=D64) - 1.0,
                    1.5 * torch.randn(40, 1, generator=g, dtype=D64)], 1)  # fmt: skip
    x0, x1, u = xu.unbind(1)
    delta = torch.stack([-0.6 * x0 + 0.3 * torch.sin(2 * x1) + 0.2 * u, -0.5 * x1 + 0.4 * x0 * u], 1)
    delta = delta + 0.02 * torch.randn(40, 2, generator=g, dtype=D64)
    dyn = exact_posterior(xu, delta, torch.full((2, 3), math.log(1.2), dtype=D64), torch.zeros(2, dtype=D64),
                          torch.full((2,), math.log(0.02**2), dtype=D64))  # fmt: skip
    pol = _UnsquashedLinear(torch.tensor([[0.8, -0.5]], dtype=D64), torch.tensor([0.1], dtype=D64))
    spec = StateSpec(2)
    m, s = _gauss(2, 23, spread=0.8)
    m_next, s_next = step(spec, *augment(spec, m, s), dyn, pol, None)
    x = _samples(m, s)
    mu, var = dyn.mean_var(torch.cat([x, pol(x)], 1))
    _check_joint(m_next, s_next, x + mu, extra_var=var)  # the GP's noise-free variance, per output
