"""How sure Table II's verdicts are: policy_mpc against each baseline, per profile and column, as the
ratio of pooled RMSEs with a 95 % interval from a paired cluster bootstrap over the walks.

The unit resampled is the walk (with all its seeds), not the tick or the run: ticks of one walk are
strongly correlated, and the seeds of one walk share its path, so the question a researcher asks of a
held-out table, whether policy_mpc would still win on other walks like these, is answered by drawing
walks. The modes are paired: a resample takes the same walks for both, and each side is pooled over
every tick of its runs, as the table is. A cell is a `win` or a `loss` by its ratio, and `clear` when
its whole interval lies on that side of 1; with 5 walks an interval is wide, so a cell lost by 0.1 %
reads as what it is, and with fewer than MIN_WALKS walks there is none. Pure numpy, no bus."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

#: Run field per metric (hilo.planner.eval_following.Run).
FIELDS = {
    "position_rmse_m": "pos_err",
    "linear_velocity_rmse_mps": "v_err",
    "angular_velocity_rmse_radps": "w_err",
    "separation_rmse_m": "sep_err",
}


#: Fewer walks than this give no interval (with one, every draw is that walk: a zero-width interval
#: that would call a 0.1 % loss clear). With 3, the interval is little more than the range of the
#: walks' own ratios.
MIN_WALKS = 3


def _sums(runs: Sequence, walk_of: Sequence[int], n_walks: int, field: str) -> tuple[np.ndarray, np.ndarray]:
    """Per walk: the sum of squared errors and the tick count over its runs."""
    sq = np.zeros(n_walks)
    n = np.zeros(n_walks)
    for r, w in zip(runs, walk_of, strict=True):
        e = np.asarray(getattr(r, field), dtype=np.float64)  # as the table pools it: a NaN stays NaN
        sq[w] += float(e @ e)
        n[w] += e.size
    return sq, n


def rmse_ratio(
    runs: Sequence,
    baseline_runs: Sequence,
    walk_of: Sequence[int],
    field: str,
    *,
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, float | list[float]]:
    """The pooled RMSE of `runs` over that of `baseline_runs` (paired: run k of each is the same walk
    and seed; `walk_of[k]` its walk), and its 95 % paired cluster-bootstrap interval over the walks."""
    if not (len(runs) == len(baseline_runs) == len(walk_of)) or not runs:
        raise ValueError("runs, baseline runs and walks must pair one to one, and be some")
    walks = sorted(set(walk_of))
    index = {w: i for i, w in enumerate(walks)}
    wk = [index[w] for w in walk_of]
    a_sq, a_n = _sums(runs, wk, len(walks), field)
    b_sq, b_n = _sums(baseline_runs, wk, len(walks), field)
    if a_n.sum() == 0 or b_n.sum() == 0 or not b_sq.sum() > 0 or not np.isfinite(a_sq.sum()):
        return {"ratio": float("nan"), "ci95": [float("nan"), float("nan")]}
    ratio = float(np.sqrt(a_sq.sum() / a_n.sum()) / np.sqrt(b_sq.sum() / b_n.sum()))
    if len(walks) < MIN_WALKS:  # every draw would be the same walk(s): no interval to speak of
        return {"ratio": ratio, "ci95": [float("nan"), float("nan")]}
    rng = np.random.default_rng(seed)
    draw = rng.integers(0, len(walks), size=(n_boot, len(walks)))
    num = np.sqrt(a_sq[draw].sum(1) / np.maximum(a_n[draw].sum(1), 1))
    den = np.sqrt(b_sq[draw].sum(1) / np.maximum(b_n[draw].sum(1), 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        boot = num / den
    boot = boot[np.isfinite(boot)]
    lo, hi = np.percentile(boot, [2.5, 97.5]) if boot.size else (np.nan, np.nan)
    return {"ratio": ratio, "ci95": [float(lo), float(hi)]}


def verdict(cell: Mapping) -> str:
    """'win' / 'loss' by the ratio, 'clear win' / 'clear loss' when the interval agrees."""
    r, (lo, hi) = cell["ratio"], cell["ci95"]
    if not np.isfinite(r):
        return "n/a"
    if r < 1.0:
        return "clear win" if hi < 1.0 else "win"  # a NaN interval (too few walks) is never clear
    if r > 1.0:
        return "clear loss" if lo > 1.0 else "loss"
    return "tie"


def compare(
    res: Mapping[str, Mapping[str, Sequence]],
    walk_of: Sequence[int],
    *,
    mode: str = "policy_mpc",
    baselines: Sequence[str] = ("kinematic", "imitation"),
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, dict[str, dict[str, dict]]]:
    """{profile: {baseline: {metric: {"ratio", "ci95", "verdict"}}}} for `mode` against each baseline
    present in `res` ({mode: {profile: [Run, ...]}}, runs of every mode in the same walk and seed order,
    `walk_of[k]` the walk of run k)."""
    out: dict = {}
    if mode not in res:
        return out
    present = [b for b in baselines if b in res and b != mode]
    for profile, runs in res[mode].items() if present else ():
        out[profile] = {}
        for b in present:
            cells = {}
            for metric, field in FIELDS.items():
                c = rmse_ratio(runs, res[b][profile], walk_of, field, n_boot=n_boot, seed=seed)
                cells[metric] = {**c, "verdict": verdict(c)}
            out[profile][b] = cells
    return out


def tally(comparison: Mapping) -> dict[str, int]:
    """Cells of a `compare` result by verdict (every profile, baseline and metric)."""
    counts: dict[str, int] = {}
    for by_baseline in comparison.values():
        for cells in by_baseline.values():
            for c in cells.values():
                counts[c["verdict"]] = counts.get(c["verdict"], 0) + 1
    return counts


def table_rows(comparison: Mapping) -> list[dict[str, str]]:
    """One row per profile and baseline, a column per metric: 'ratio [lo, hi] verdict'."""
    rows = []
    for profile, by_baseline in comparison.items():
        for b, cells in by_baseline.items():
            row = {"profile": profile, "against": b}
            for metric, c in cells.items():
                lo, hi = c["ci95"]
                row[metric] = f"{c['ratio']:.3f} [{lo:.2f}, {hi:.2f}] {c['verdict']}"
            rows.append(row)
    return rows
