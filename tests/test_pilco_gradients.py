"""Autograd gradients of every block and of the long-term cost against finite differences."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.autograd import gradcheck

from hilo.models.pilco import LinearPolicy, RBFPolicy, SaturatingCost, StateSpec, rollout
from hilo.models.pilco.kernels import GPPosterior, exact_posterior
from hilo.models.pilco.moment_matching import (
    angle_augmentation,
    gp_moments,
    gp_moments_reference,
    trig_moments,
)
from hilo.models.pilco.prediction import augment
from hilo.models.pilco.sparse import fitc_nlml

D64 = torch.float64


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small dense ops: one thread is much faster than two on a shared 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


G = torch.Generator().manual_seed(0)


def _lower(d):
    return (
        torch.tril(torch.randn(d, d, generator=G, dtype=D64)) * 0.4 + 0.5 * torch.eye(d, dtype=D64)
    ).requires_grad_()


def test_gp_moments_gradients():
    x = torch.randn(8, 3, generator=G, dtype=D64)
    y = torch.randn(8, 2, generator=G, dtype=D64)
    ll = (0.3 * torch.randn(2, 3, generator=G, dtype=D64)).requires_grad_()
    lsf2 = torch.zeros(2, dtype=D64, requires_grad=True)
    m = (0.3 * torch.randn(3, generator=G, dtype=D64)).requires_grad_()
    lo = _lower(3)

    def f(m, lo, ll, lsf2):
        post = exact_posterior(x, y, ll, lsf2, torch.full((2,), -3.0, dtype=D64))
        mean, cov, c = gp_moments(post, m, lo @ lo.T)
        return mean, cov, c

    assert gradcheck(f, (m, lo, ll, lsf2), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_gp_moments_constant_posterior_gradients_and_reference():
    # the planning case: dynamics posterior fixed, gradients only through the input distribution
    # (the hand-written backward of the exponent sum); equal to the direct implementation
    x = torch.randn(10, 3, generator=G, dtype=D64)
    y = torch.randn(10, 3, generator=G, dtype=D64)
    post = exact_posterior(x, y, 0.3 * torch.randn(3, 3, generator=G, dtype=D64), torch.zeros(3, dtype=D64),
                           torch.full((3,), -3.0, dtype=D64))  # fmt: skip
    m = (0.3 * torch.randn(3, generator=G, dtype=D64)).requires_grad_()
    lo = _lower(3)
    assert gradcheck(lambda m, lo: gp_moments(post, m, lo @ lo.T), (m, lo), eps=1e-6, atol=1e-6, rtol=1e-4)
    s = lo @ lo.T
    for fast, ref in zip(gp_moments(post, m, s), gp_moments_reference(post, m, s), strict=True):
        assert torch.allclose(fast, ref, rtol=1e-9, atol=1e-12 * float(ref.detach().abs().max()))


def _grads_of_random_functional(fn, inputs, seed=5):
    """Outputs and d/d(inputs) of sum(out_k * G_k) for fixed random G_k: compares two implementations."""
    g = torch.Generator().manual_seed(seed)
    inputs = [t.detach().clone().requires_grad_() for t in inputs]
    outs = fn(*inputs)
    total = sum((o * torch.randn(o.shape, generator=g, dtype=D64)).sum() for o in outs)
    grads = torch.autograd.grad(total, inputs)
    return [o.detach() for o in outs], list(grads)


def _assert_close_rel(a, b, rtol):
    scale = float(b.abs().max()) or 1.0
    assert float((a - b).abs().max()) <= rtol * scale, (a, b)


@pytest.mark.parametrize("e", [1, 2])
def test_rbf_network_moments_hand_written_gradients(e):
    # the policy's block on the CPU (gp_moments_numpy): its gradient with respect to the input
    # distribution and to every network parameter, against finite differences and against autograd
    # through the direct implementation
    x = torch.randn(7, 3, generator=G, dtype=D64)
    beta = torch.randn(e, 7, generator=G, dtype=D64)
    ll = 0.3 * torch.randn(e, 3, generator=G, dtype=D64)
    lsf2 = 0.2 * torch.randn(e, generator=G, dtype=D64)
    m = 0.3 * torch.randn(3, generator=G, dtype=D64)
    lo = _lower(3).detach()

    def numpy_path(m, lo, x, beta, ll, lsf2):
        return gp_moments(GPPosterior(x, beta, None, ll, lsf2), m, lo @ lo.T)

    def autograd_path(m, lo, x, beta, ll, lsf2):
        return gp_moments_reference(GPPosterior(x, beta, None, ll, lsf2), m, lo @ lo.T)

    args = [t.clone().requires_grad_() for t in (m, lo, x, beta, ll, lsf2)]
    assert gradcheck(numpy_path, args, eps=1e-6, atol=1e-6, rtol=1e-4)
    (o1, g1), (o2, g2) = (_grads_of_random_functional(f, args) for f in (numpy_path, autograd_path))
    for a, b in zip(o1 + g1, o2 + g2, strict=True):
        _assert_close_rel(a, b, 1e-10)


def test_fixed_gp_moments_hand_written_gradients_match_autograd():
    # the dynamics block on the CPU: posterior fixed, gradient through (m, S) only, equal to autograd
    # through the direct implementation on a 3-output GP (all six output pairs)
    x = torch.randn(12, 4, generator=G, dtype=D64)
    y = torch.randn(12, 3, generator=G, dtype=D64)
    post = exact_posterior(x, y, 0.3 * torch.randn(3, 4, generator=G, dtype=D64), 0.2 * torch.randn(3, dtype=D64),
                           torch.full((3,), -3.0, dtype=D64))  # fmt: skip
    m, lo = 0.3 * torch.randn(4, generator=G, dtype=D64), _lower(4).detach()
    (o1, g1), (o2, g2) = (
        _grads_of_random_functional(lambda m, lo, f=f: f(post, m, lo @ lo.T), [m, lo])
        for f in (gp_moments, gp_moments_reference)
    )
    for a, b in zip(o1 + g1, o2 + g2, strict=True):
        _assert_close_rel(a, b, 1e-9)


def test_cuda_code_paths_agree_with_the_cpu_ones():
    # CUDA runs the blocks through torch autograd (the trigonometric block and expected cost with
    # xp = torch, the fixed GP through _gp_moments_fast): that path on CPU tensors against the numpy one
    from hilo.models.pilco import implementation

    x = torch.randn(9, 4, generator=G, dtype=D64)
    y = torch.randn(9, 2, generator=G, dtype=D64)
    post = exact_posterior(x, y, 0.3 * torch.randn(2, 4, generator=G, dtype=D64), torch.zeros(2, dtype=D64),
                           torch.full((2,), -3.0, dtype=D64))  # fmt: skip
    pol = RBFPolicy.random(6, np.zeros(4), np.eye(4), [2.0], torch.Generator().manual_seed(4))
    m, lo = 0.3 * torch.randn(4, generator=G, dtype=D64), _lower(4).detach()
    a, ph, amp = angle_augmentation(2)
    cost = SaturatingCost([0.2, 0.0, 1.0], np.diag([1.0, 2.0, 0.5]), idx=(0, 2, 3))

    def blocks(m, lo):
        s = lo @ lo.T
        return (*gp_moments(post, m, s), *pol.moments(m, s), *trig_moments(m[:2], s[:2, :2], a, ph, amp),
                cost.expected(m, s).reshape(1))  # fmt: skip

    o1, g1 = _grads_of_random_functional(blocks, [m, lo])
    with implementation.autograd_implementation():
        o2, g2 = _grads_of_random_functional(blocks, [m, lo])
        assert implementation.numpy_backend(m) is False
    for p, q in zip(o1 + g1, o2 + g2, strict=True):
        _assert_close_rel(p, q, 1e-9)


def test_trig_and_cost_gradients():
    a, ph, amp = angle_augmentation(2)
    m = torch.tensor([0.3, -1.1], dtype=D64, requires_grad=True)
    lo = _lower(2)
    assert gradcheck(lambda m, lo: trig_moments(m, lo @ lo.T, a, ph, amp), (m, lo), eps=1e-6, atol=1e-7)
    cost = SaturatingCost([0.2, 0.0], np.array([[1.5, 0.2], [0.2, 0.7]]))
    assert gradcheck(lambda m, lo: cost.expected(m, lo @ lo.T), (m, lo), eps=1e-6, atol=1e-7)


def test_fitc_likelihood_gradients():
    x = torch.randn(12, 2, generator=G, dtype=D64)
    y = torch.randn(12, 2, generator=G, dtype=D64)
    z = torch.randn(4, 2, generator=G, dtype=D64, requires_grad=True)
    ll = torch.zeros(2, 2, dtype=D64, requires_grad=True)
    assert gradcheck(lambda z, ll: fitc_nlml(x, y, z, ll, torch.zeros(2, dtype=D64), torch.full((2,), -2.0, dtype=D64)),
                     (z, ll), eps=1e-6, atol=1e-5, rtol=1e-4)  # fmt: skip


def _small_task():
    spec = StateSpec(2, angle_idx=(0,), policy_idx=(1, 2, 3), dyn_idx=(1, 2, 3))
    x = torch.randn(15, 4, generator=G, dtype=D64)
    y = 0.1 * torch.randn(15, 2, generator=G, dtype=D64)
    dyn = exact_posterior(x, y, torch.zeros(2, 4, dtype=D64), torch.full((2,), -2.0, dtype=D64),
                          torch.full((2,), -6.0, dtype=D64))  # fmt: skip
    cost = SaturatingCost([0.0, 1.0], np.eye(2), idx=(2, 3))
    m0 = torch.tensor([3.0, 0.0], dtype=D64)
    s0 = 0.01 * torch.eye(2, dtype=D64)
    return spec, dyn, cost, m0, s0


def _fd_check(module, objective, n_coords=12, eps=1e-6):
    """Autograd gradient of objective() w.r.t. module parameters vs central finite differences."""
    params = list(module.parameters())
    for p in params:
        p.grad = None
    objective().backward()
    g = torch.Generator().manual_seed(3)
    for p in params:
        flat = p.data.view(-1)
        for k in torch.randperm(flat.numel(), generator=g)[: max(1, n_coords // len(params))]:
            old = float(flat[k])
            with torch.no_grad():
                flat[k] = old + eps
                jp = float(objective())
                flat[k] = old - eps
                jm = float(objective())
                flat[k] = old
            fd = (jp - jm) / (2 * eps)
            ad = float(p.grad.view(-1)[k])
            assert abs(fd - ad) <= 1e-5 + 1e-4 * abs(fd), (fd, ad)


def test_long_term_cost_gradient_wrt_rbf_policy_parameters():
    spec, dyn, cost, m0, s0 = _small_task()
    pol = RBFPolicy.random(5, np.zeros(3), np.eye(3), [2.0], torch.Generator().manual_seed(1))
    _fd_check(pol, lambda: rollout(spec, m0, s0, 6, dyn, pol, cost)[0])


def test_long_term_cost_gradient_wrt_linear_policy_parameters():
    spec, dyn, cost, m0, s0 = _small_task()
    pol = LinearPolicy(0.3 * torch.randn(1, 3, generator=G, dtype=D64), torch.zeros(1, dtype=D64), [2.0])
    _fd_check(pol, lambda: rollout(spec, m0, s0, 5, dyn, pol, cost)[0])


def test_exploration_term_is_b_times_the_cost_sd_summed_and_has_its_gradient():
    # PILCO's cost.expl: J = sum_t E[c_t] + b sd[c_t], each sd from the predicted state's Gaussian
    spec, dyn, cost, m0, s0 = _small_task()
    pol = RBFPolicy.random(5, np.zeros(3), np.eye(3), [2.0], torch.Generator().manual_seed(3))
    with torch.no_grad():
        j0, ms, ss, cs = rollout(spec, m0, s0, 6, dyn, pol, cost)
        sd = torch.stack([torch.sqrt(cost.variance(*augment(spec, ms[t], ss[t]), t)) for t in range(1, 7)])
        j, *_ = rollout(spec, m0, s0, 6, dyn, pol, cost, exploration=-0.3)
    assert float(sd.min()) > 1e-3  # the predicted states are uncertain: the term is not empty
    assert float(j0) == pytest.approx(float(cs.sum()), abs=1e-12)
    assert float(j) == pytest.approx(float(cs.sum() - 0.3 * sd.sum()), abs=1e-10)
    _fd_check(pol, lambda: rollout(spec, m0, s0, 6, dyn, pol, cost, exploration=-0.3)[0])


def test_rollout_covariances_symmetric_psd():
    spec, dyn, cost, m0, s0 = _small_task()
    pol = RBFPolicy.random(5, np.zeros(3), np.eye(3), [2.0], torch.Generator().manual_seed(2))
    with torch.no_grad():
        j, ms, ss, cs = rollout(spec, m0, s0, 20, dyn, pol, cost)
    assert torch.isfinite(j) and 0.0 <= float(cs.min()) and float(cs.max()) <= 1.0
    for s in ss:
        assert torch.allclose(s, s.T, atol=1e-12)
        assert float(torch.linalg.eigvalsh(s).min()) >= -1e-10


def test_posterior_is_plain_data():
    # moment matching needs only the factorised posterior; hyperparameters are not re-factorised per step
    spec, dyn, *_ = _small_task()
    assert isinstance(dyn, GPPosterior) and dyn.iK.shape == (2, 15, 15)
    w1 = dyn.weights
    assert dyn.weights is w1  # cached once


def test_a_float32_start_rolls_out_as_float64():
    """A start state in float32 failed deep inside the prediction ("expected m1 and m2 to have the
    same dtype"): the rollout works in float64 whatever it is given."""
    spec, dyn, cost, m0, s0 = _small_task()
    pol = RBFPolicy.random(5, np.zeros(3), np.eye(3), [2.0], torch.Generator().manual_seed(1))
    with torch.no_grad():
        j64 = rollout(spec, m0, s0, 6, dyn, pol, cost)[0]
        j32 = rollout(spec, m0.float(), s0.float(), 6, dyn, pol, cost)[0]
    assert j32.dtype == torch.float64 and float(j32) == pytest.approx(float(j64), rel=1e-6)


def test_random_rbf_centres_from_a_singular_input_covariance():
    """A duplicated EMG channel at large units: the input covariance is singular far beyond the fixed
    1e-9 jitter, and a raw torch LinAlgError left the policy search."""
    c = 1e8 * np.array([[1.0, 1.0], [1.0, 1.0]])
    pol = RBFPolicy.random(5, np.zeros(2), c, [2.0], torch.Generator().manual_seed(1))
    assert torch.isfinite(pol.centres).all()
