"""Table II's verdicts with their uncertainty: the paired cluster bootstrap of RMSE ratios."""

from __future__ import annotations

import numpy as np
import pytest

from hilo.planner import comparison as C


class _Run:
    def __init__(self, e):
        e = np.asarray(e, dtype=np.float64)
        self.pos_err = self.v_err = self.w_err = self.sep_err = e


def _runs(scales, n=50, seed=0):
    rng = np.random.default_rng(seed)
    return [_Run(s * rng.standard_normal(n)) for s in scales]


def test_identical_runs_tie_exactly():
    a = _runs([1.0, 2.0, 0.5])
    c = C.rmse_ratio(a, a, [0, 1, 2], "pos_err")
    assert c["ratio"] == pytest.approx(1.0) and c["ci95"] == pytest.approx([1.0, 1.0])
    assert C.verdict(c) == "tie"


def test_half_the_error_on_every_walk_is_a_clear_win_and_the_reverse_a_clear_loss():
    base = _runs([1.0, 2.0, 0.5, 1.5, 0.8])
    half = [_Run(0.5 * r.pos_err) for r in base]
    c = C.rmse_ratio(half, base, range(5), "pos_err")
    assert c["ratio"] == pytest.approx(0.5) and c["ci95"] == pytest.approx([0.5, 0.5])
    assert C.verdict(c) == "clear win"
    assert C.verdict(C.rmse_ratio(base, half, range(5), "pos_err")) == "clear loss"


def test_a_walk_won_and_a_walk_lost_leave_the_interval_across_one():
    """Better on four walks, much worse on the fifth: pooled it loses, but drawing other walks like
    these it could win, and the interval says so (a verdict on 5 walks is not a clear one)."""
    base = _runs([1.0, 1.0, 1.0, 1.0, 1.0])
    mixed = [_Run(f * r.pos_err) for f, r in zip([0.8, 0.8, 0.8, 0.8, 1.6], base, strict=True)]
    c = C.rmse_ratio(mixed, base, range(5), "pos_err")
    assert c["ratio"] > 1.0 and c["ci95"][0] < 1.0 < c["ci95"][1]
    assert C.verdict(c) == "loss"


def test_the_bootstrap_draws_walks_not_runs():
    """Two seeds of each walk, one far better and one far worse than the baseline: the seeds of a walk
    go together, so the interval lies within the walks' own ratios (1.04-1.12), where drawing runs
    alone would reach down to the good seeds' 0.5."""
    base = [_Run(np.ones(50)) for _ in range(6)]
    f = [0.5, 1.5, 0.6, 1.4, 0.7, 1.3]  # the runs of walk 0 (two seeds), of walk 1, of walk 2
    other = [_Run(np.full(50, k)) for k in f]
    c = C.rmse_ratio(other, base, [0, 0, 1, 1, 2, 2], "pos_err", n_boot=4000)
    walks = [np.sqrt((a * a + b * b) / 2) for a, b in zip(f[::2], f[1::2], strict=True)]
    assert min(walks) - 1e-9 <= c["ci95"][0] <= c["ci95"][1] <= max(walks) + 1e-9


def test_too_few_walks_give_no_interval_and_no_clear_verdict():
    """One walk with three seeds, 0.1 % worse: every draw would be that walk, a zero-width interval
    calling the loss clear. Below MIN_WALKS walks the interval is NaN and the verdict a plain loss."""
    base = _runs([1.0, 1.0, 1.0])
    worse = [_Run(1.001 * r.pos_err) for r in base]
    c = C.rmse_ratio(worse, base, [0, 0, 0], "pos_err")
    assert c["ratio"] == pytest.approx(1.001) and all(np.isnan(c["ci95"]))
    assert C.verdict(c) == "loss"


def test_runs_must_pair():
    with pytest.raises(ValueError):
        C.rmse_ratio(_runs([1.0, 1.0]), _runs([1.0]), [0, 1], "pos_err")


def test_compare_covers_every_profile_baseline_and_column():
    res = {
        "policy_mpc": {"normal": _runs([0.5] * 3), "slow": _runs([2.0] * 3)},
        "kinematic": {"normal": _runs([1.0] * 3), "slow": _runs([1.0] * 3)},
        "mpc": {"normal": _runs([9.0] * 3), "slow": _runs([9.0] * 3)},
    }
    out = C.compare(res, [0, 1, 2])
    assert set(out) == {"normal", "slow"} and set(out["normal"]) == {"kinematic"}  # no imitation run
    assert set(out["normal"]["kinematic"]) == set(C.FIELDS)
    assert {c["verdict"] for c in out["normal"]["kinematic"].values()} == {"clear win"}
    assert {c["verdict"] for c in out["slow"]["kinematic"].values()} == {"clear loss"}
    assert C.tally(out) == {"clear win": 4, "clear loss": 4}
    assert len(C.table_rows(out)) == 2
    # nothing to compare against: no comparison at all (an empty one read "beats  in 4 of 4 cells")
    assert C.compare({"policy_mpc": res["policy_mpc"], "mpc": res["mpc"]}, [0, 1, 2]) == {}
