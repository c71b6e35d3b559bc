"""`hilo eval tracking`: the leg tracker on the recorded real laser file, against the hand annotation;
or (`--walking`) on simulated rollator scans of the real walking mocap trials, against the mocap.

    hilo eval tracking [--scans FILE.npz --truth FILE.csv] [--split all|tune|report] [--json]
    hilo eval tracking --walking [DIR] [--split all|tune|report] [--legs auto|model] [--json]

Real recording, metrics per method (the tracker; the nearest-cluster baseline started at the first
annotation): tracked_frac (annotated scans where the user is reported, not lost, within the 0.3 m
gate), position_rmse_m (over those), position_rmse_all_m (over all annotated scans, a miss counted at
0.3 m), reacquisitions_count (lost -> found while the annotation is continuous).

Walking trials (DIR: a folder of C3D trials like walking/c3d/, of pelvis CSVs like
walking/pelvis_csv/, or walking/ with both; default the shared walking/): the tracker's rollator
preset, CoM RMSE against the mocap pelvis and stride-length error against the mocap strides, per
trial and pooled, separately for trials whose legs come from their own markers (`own_markers`) and
for those with legs from the gait model (`gait_model`); see `hilo.sensing.tracking_walking`. Split:
tune = the trial folders the preset was tuned on, report = the others.
"""

from __future__ import annotations

import argparse
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from hilo.algorithms.legtracking import PersonTracker, ScanGeometry, TrackerConfig
from hilo.algorithms.legtracking.scan import ScanProjector
from hilo.algorithms.legtracking.segmentation import SegmentationConfig, segment_scan
from hilo.core import cli_args
from hilo.core.report import emit, flatten_tables, format_table, run_info
from hilo.data.legtracker import (
    Annotations,
    LaserRecording,
    default_paths,
    followed_person_id,
    load_annotations,
    load_scans,
)
from hilo.data.paths import data_path
from hilo.sensing import tracking_walking as tw
from hilo.sensing.tracking_walking import WalkingEvalConfig

log = logging.getLogger(__name__)

GATE_M = 0.3  # the definition of "tracked"


@dataclass
class Trace:
    xy: np.ndarray  # scans x 2, the reported position (NaN before the first one)
    found: np.ndarray  # scans, bool


def geometry_of(rec: LaserRecording) -> ScanGeometry:
    return ScanGeometry(rec.angle_min, rec.angle_increment, rec.n_beams, rec.range_min, rec.range_max)


def run_tracker(rec: LaserRecording, cfg: TrackerConfig | None = None, progress: bool = False) -> Trace:
    tr = PersonTracker(geometry_of(rec), cfg)
    n = rec.ranges.shape[0]
    xy = np.full((n, 2), np.nan)
    found = np.zeros(n, dtype=bool)
    it = range(n)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="tracker", unit="scan", leave=False)
    for k in it:
        e = tr.update(rec.ranges[k], rec.stamp_s[k])
        xy[k] = (e.x, e.y)
        found[k] = e.found
    return Trace(xy, found)


#: The nearest-cluster baseline's estimate joins the clusters this close to the nearest one.
BASELINE_PERSON_M = 0.45


def run_nearest_cluster(rec: LaserRecording, ann: Annotations) -> Trace:
    """Baseline, as the issue defines it: from the first annotation on, the jump-distance cluster
    nearest to the last estimate, however far (no gate: it follows whatever is nearest, and does not
    recover once that is someone or something else); it holds its estimate, reported lost, only on a
    scan without any cluster. The estimate is the mean of the centroids of that cluster and of those
    within BASELINE_PERSON_M of it (a person's other leg): the nearest cluster alone is mostly one
    leg, ~0.1 m off the person's centre that the annotation marks (position RMSE 0.141 m against 0.096
    m, tracked_frac 0.955 against 0.958: the baseline is not handicapped by what it reports)."""
    geom = geometry_of(rec)
    proj, scfg = ScanProjector(geom), SegmentationConfig()
    n = rec.ranges.shape[0]
    xy, found = np.full((n, 2), np.nan), np.zeros(n, dtype=bool)
    k0 = int(ann.scan_index[0])
    est = ann.xy[0].copy()
    for k in range(k0, n):
        seg = segment_scan(*proj.project(rec.ranges[k]), geom.angle_increment, scfg)
        if len(seg):
            c = seg.centroid
            nearest = c[int(np.argmin(np.hypot(*(c - est).T)))]
            est = c[np.hypot(*(c - nearest).T) <= BASELINE_PERSON_M].mean(axis=0)
            found[k] = True
        xy[k] = est
    return Trace(xy, found)


def score(trace: Trace, ann: Annotations, mask: np.ndarray | None = None) -> dict[str, float]:
    idx = ann.scan_index
    truth = ann.xy
    cont = np.zeros(idx.size, dtype=bool)
    cont[1:] = np.diff(idx) == 1  # annotation continuous from the previous scan
    if mask is not None:
        idx, truth, cont = idx[mask], truth[mask], cont[mask]
    err = np.hypot(*(trace.xy[idx] - truth).T)
    err = np.where(np.isfinite(err), err, math.inf)
    ok = trace.found[idx] & (err <= GATE_M)
    rmse = float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else math.nan
    rmse_all = float(np.sqrt(np.mean(np.where(ok, err, GATE_M) ** 2)))
    prev_found = trace.found[np.maximum(idx - 1, 0)]
    # Re-acquisition: found again after having been found before (the first acquisition is not one).
    seen_before = np.concatenate(([0], np.cumsum(trace.found)[:-1])) > 0
    reacq = int((cont & ~prev_found & trace.found[idx] & seen_before[idx]).sum())
    return {
        "tracked_frac": float(ok.mean()),
        "position_rmse_m": rmse,
        "position_rmse_all_m": rmse_all,
        "reacquisitions_count": reacq,
        "annotated_scans_count": int(idx.size),
    }


def split_mask(ann: Annotations, split: str) -> np.ndarray | None:
    half = ann.scan_index.size // 2
    m = np.zeros(ann.scan_index.size, dtype=bool)
    if split == "tune":
        m[:half] = True
    elif split == "report":
        m[half:] = True
    else:
        return None
    return m


TRIAL_COLUMNS = (
    "trial", "legs", "split", "com_rmse_m", "com_bias_along_m", "legs_pelvis_along_m",
    "com_rmse_given_offset_m", "found_frac", "acquire_s",
    "stride_error_m", "stride_bias_m", "strides_matched_count", "strides_true_count",
)  # fmt: skip
POOL_COLUMNS = (
    "set", "trials_count", "com_rmse_m", "com_rmse_worst_trial_m", "com_rmse_given_offset_m", "stride_error_m",
    "stride_error_worst_trial_m", "stride_detected_frac", "strides_matched_count", "found_frac",
    "acquire_max_s",
)  # fmt: skip


def eval_walking(
    root: str | Path,
    split: str = "all",
    legs: str = "auto",
    tracker_cfg: TrackerConfig | None = None,
    cfg: WalkingEvalConfig | None = None,
    only: list[str] | None = None,
    progress: bool = False,
) -> tuple[dict, dict, str]:
    """(metrics, run extras, text) of the walking-trial evaluation; `only`: trial names to keep."""
    cfg = cfg or WalkingEvalConfig()
    tracker_cfg = tracker_cfg or TrackerConfig.rollator()
    sources = tw.discover(root)
    if legs == "model":  # one gait-model user per trial: its C3D's pelvis would score it a second time
        csv_names = {s.name for s in sources if s.kind == "csv"}
        sources = [s for s in sources if not (s.kind == "c3d" and s.name in csv_names)]
    if only:
        sources = [s for s in sources if any(o in s.name for o in only)]
    if split != "all":
        sources = [s for s in sources if (s.group in cfg.tune_groups) == (split == "tune")]
    if not sources:
        raise cli_args.UsageError(
            f"no walking trials (C3D or pelvis CSV) under {root} for split {split}"
            + (f" whose name contains {' or '.join(only)}" if only else "")
        )
    it = sources
    if progress:
        from tqdm import tqdm

        it = tqdm(sources, desc="trials", unit="trial", leave=False)
    per: dict[str, dict[str, dict]] = {tw.OWN: {}, tw.MODEL: {}}
    raw: dict[str, list[tuple[str, dict]]] = {tw.OWN: [], tw.MODEL: []}
    shin: dict[str, str] = {}
    for src in it:
        user = tw.load_user(src, legs=legs)
        run = tw.run_trial(user, tracker_cfg, cfg, name=src.name)
        sc = tw.score_run(run, cfg)
        sp = "tune" if src.group in cfg.tune_groups else "report"
        raw[run.legs_from].append((sp, sc))
        key = src.name if src.name not in per[run.legs_from] else f"{src.name} ({src.kind})"
        per[run.legs_from][key] = tw.public(sc)
        shin[f"{run.legs_from}:{key}"] = user.meta.get("shin_source", "gait_model")
    metrics: dict = {g: tw.pool([sc for _, sc in raw[g]]) for g in (tw.OWN, tw.MODEL)}
    if split == "all":
        for g in (tw.OWN, tw.MODEL):
            metrics[f"{g}_by_split"] = {
                sp: tw.pool([sc for s2, sc in raw[g] if s2 == sp]) for sp in ("tune", "report")
            }
    metrics["trials"] = per
    rows = []
    for g in (tw.OWN, tw.MODEL):
        for name, sc in per[g].items():
            grp = name.split("/")[0].split("__")[0]
            rows.append(
                {"trial": name, "legs": g, "split": "tune" if grp in cfg.tune_groups else "report", **sc}
            )
    pools = [{"set": g, **metrics[g]} for g in (tw.OWN, tw.MODEL) if metrics[g]["trials_count"]]
    if split == "all":
        for g in (tw.OWN, tw.MODEL):
            for sp, m in metrics[f"{g}_by_split"].items():
                if m["trials_count"]:
                    pools.append({"set": f"{g} ({sp})", **m})
    text = (
        f"tracking on simulated rollator scans of the walking trials in {root} (split {split}, legs {legs})\n"
        + format_table(rows, TRIAL_COLUMNS)
        + "\n\n"
        + format_table(pools, POOL_COLUMNS)
    )
    extra = {
        "walking_dir": str(root),
        "split": split,
        "legs": legs,
        "tune_groups": list(cfg.tune_groups),
        "eval_config": asdict(cfg),
        "shin_source": shin,
        "files": [str(s.path) for s in sources],
    }
    return metrics, extra, text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--walking",
        nargs="?",
        const="",  # no type=: argparse would run the const through it, "" becoming the folder "."
        metavar="DIR",
        help="simulated rollator scans of the walking trials in DIR (default: the shared walking/)",
    )
    ap.add_argument(
        "--legs",
        choices=("auto", "model"),
        default="auto",
        help="--walking: legs from a C3D's own markers where it has them (auto), or the gait model always",
    )
    ap.add_argument("--trial", action="append", help="--walking: only trials whose name contains this")
    ap.add_argument(
        "--scans",
        type=cli_args.existing_file,
        help="recorded scans (.npz); default: the shared outdoor recording",
    )
    ap.add_argument("--truth", type=cli_args.existing_file, help="annotation (.csv) matching --scans")
    ap.add_argument(
        "--split",
        choices=("all", "tune", "report"),
        default="all",
        help="score all annotated scans, the first half (tuning) or the second half (report)",
    )
    ap.add_argument("--estimator", choices=("points", "legs", "circles"), help="person position estimator")
    ap.add_argument("--json", action="store_true", help="end with one JSON line")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.walking is not None:
        if args.scans or args.truth:
            ap.error("--walking does not take --scans/--truth")
        if args.walking:
            try:
                cli_args.existing_dir(args.walking)
            except argparse.ArgumentTypeError as e:
                ap.error(f"--walking: {e}")
        root = Path(args.walking) if args.walking else data_path("walking")
        tcfg = TrackerConfig.rollator()
        if args.estimator:
            tcfg.position_estimator = args.estimator
        ecfg = WalkingEvalConfig()
        metrics, extra, text = eval_walking(
            root, args.split, args.legs, tcfg, ecfg, only=args.trial, progress=True
        )
        files = extra.pop("files")
        run = run_info(config=asdict(tcfg), files=files, seeds=ecfg.world_seed, **extra)
        # one level of tables: `own_markers`, `own_markers_by_split/tune`, `trials/own_markers/<trial>`
        emit(flatten_tables(metrics), run, as_json=args.json, text=text)
        return 0
    if args.scans is None and args.truth is None:
        s, t = default_paths()
        args.scans, args.truth = str(s), str(t)
    if args.scans is None or args.truth is None:
        ap.error("--scans and --truth go together")
    rec = load_scans(args.scans)
    pid = followed_person_id(args.truth)
    ann = load_annotations(args.truth, rec.bag_time_s, pid)
    cfg = TrackerConfig()
    if args.estimator:
        cfg.position_estimator = args.estimator
    mask = split_mask(ann, args.split)
    tracker = score(run_tracker(rec, cfg, progress=True), ann, mask)
    baseline = score(run_nearest_cluster(rec, ann), ann, mask)
    metrics = {"tracker": tracker, "nearest_cluster": baseline}
    rows = [{"method": name, **m} for name, m in metrics.items()]
    text = (
        f"tracking on {args.scans} (person_id {pid}, the most annotated; split {args.split})\n"
        + format_table(rows)
    )
    run = run_info(
        config=asdict(cfg),
        files=[args.scans, args.truth],
        person_id=pid,
        split=args.split,
        gate_m=GATE_M,
        unmatched_annotations_count=ann.unmatched_count,
    )
    emit(metrics, run, as_json=args.json, text=text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
