"""`hilo eval prediction`: forecast errors of the intention models beside their baselines.

    hilo eval prediction --walking DIR [--json] [--weights DIR] [--include-training]
    hilo eval prediction --ethucy DIR [--json] [--weights DIR]

--walking: every pelvis-format trial of DIR (resampled to 28 ms) that the committed HuMIM did not
train or validate on (read from its weights' split; `--include-training` evaluates all, marked):
ADE and FDE over T = 10 steps of 28 ms for HuMIM, constant velocity (the state's velocity, the
last step's and the last two steps', see `hilo.intention.metrics`) and holding the last position,
per trial and pooled over all windows; each history from the mocap up to its last step only
(`causal_states`), each future the trial's zero-phase truth. Then HuMIM given the leg tracker's output on simulated scans
of the same trials under every gait profile, against the truth (`hilo.intention.tracked`), beside
the mocap-only model and the baselines. Then the coupling forecaster beside holding the last value:
MAE of separation and bearing on the same held-out trials and on ETH/UCY tracks of
`ethucy/raw/val/`, under every gait profile of the simulator.

--ethucy: the standard leave-one-out protocol on the layout of `ethucy/` (8 observed, 12
predicted steps of 0.4 s, every 20-step run of a pedestrian in `<scene>/test/`), per scene and
averaged over the five scenes: constant velocity (last-step velocity) and the HuMIM variant
trained for that scene only on `<scene>/train/` (`hilo train humim --ethucy-loo`).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np
import torch

from hilo.core import cli_args
from hilo.core.report import emit, flatten_tables, format_table, run_info
from hilo.data import ethucy, walking
from hilo.data.trajectory import causal_resample
from hilo.intention import data as idata
from hilo.intention import metrics
from hilo.intention.predictor import WEIGHTS_DIR
from hilo.models import coupling as cm
from hilo.models import humim as hm
from hilo.models import weights

log = logging.getLogger(__name__)

EVAL_SEEDS = (0, 1, 2)  # draws of each random profile per held-out path
ETHUCY_EVAL_TRACKS = 100  # tracks of ethucy/raw/val for the coupling evaluation


def load_model(directory: Path, name: str, build, model: str):
    pkg = weights.load(directory, name)
    return weights.verify(pkg, build, expected_model=model), pkg


def forecast(model: torch.nn.Module, hist: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        return np.concatenate(
            [
                model(torch.as_tensor(hist[i : i + 8192], dtype=torch.float32)).numpy()
                for i in range(0, len(hist), 8192)
            ]
        )


def position_table(
    model, hist: np.ndarray, fut: np.ndarray, horizon: int, dt: float, mocap=None
) -> dict[str, dict]:
    out = {}
    if mocap is not None:
        out["humim_mocap"] = metrics.summary(forecast(mocap, hist), fut)
    if model is not None:
        out["humim"] = metrics.summary(forecast(model, hist), fut)
    out["constant_velocity"] = metrics.summary(metrics.constant_velocity(hist, horizon, dt, "state"), fut)
    out["constant_velocity_last_step"] = metrics.summary(
        metrics.constant_velocity(hist, horizon, dt, "diff"), fut
    )
    out["constant_velocity_two_steps"] = metrics.summary(
        metrics.constant_velocity(hist, horizon, dt, "diff2"), fut
    )
    out["hold"] = metrics.summary(metrics.hold(hist, horizon), fut)
    return out


def load_mocap(wdir: Path):
    """The mocap-only HuMIM that `humim` was fine-tuned from, or None (no fine-tuning done)."""
    try:
        return load_model(wdir, "humim_mocap", hm.build, hm.MODEL_NAME)[0]
    except FileNotFoundError:
        return None


def causal_states(traj) -> np.ndarray:
    """The (N, 4) states an online estimator has of a resampled trial (`causal_resample` of its raw
    samples: the last at or before each step, the velocity over the step before), on the trial's own
    grid: a forecast's history must not read its future. The trial's zero-phase states (the 6 Hz
    filter, the whole-trial spline) carry ~0.1 s of it into each history's last steps: on them HuMIM
    (mocap) had ADE 1.30 cm against constant velocity's 1.55, 16 % ahead. Unfiltered: the markers are
    precise to ~1 mm, and the filter run forwards would lag the pelvis ~70 ms (8 cm at 1.2 m/s)."""
    raw = walking.load_pelvis(traj.source, resampled=False)
    _, xy, v = causal_resample(raw.t, raw.xy, period_s=traj.meta["resampled_period_s"])
    return np.concatenate([xy, v], axis=1)


def eval_walking(directory: Path, wdir: Path, include_training: bool = False) -> tuple[dict, list[str], str]:
    model, pkg = load_model(wdir, "humim", hm.build, hm.MODEL_NAME)
    mocap = load_mocap(wdir)
    cfg = model.cfg
    split = pkg.meta.get("training", {}).get("split", {})
    seen = set(split.get("train", [])) | set(split.get("val", []))
    trials = idata.load_trials(directory)
    held = [t for t in trials if include_training or t.meta["name"] not in seen]
    if not held:
        raise SystemExit(f"every trial of {directory} was used in training; pass --include-training")
    per_trial, hs, fs = {}, [], []
    for t in held:
        h, f = idata.windows(causal_states(t), cfg.history, cfg.horizon, future=idata.states(t))
        if not len(h):
            continue
        per_trial[t.meta["name"]] = position_table(model, h, f, cfg.horizon, cfg.dt_s, mocap)
        hs.append(h)
        fs.append(f)
    pooled = position_table(model, np.concatenate(hs), np.concatenate(fs), cfg.horizon, cfg.dt_s, mocap)
    res = {"overall": pooled, "per_trial": per_trial}
    cv = pooled["constant_velocity"]
    for name in ("humim", "humim_mocap"):
        if name in pooled:
            h = pooled[name]
            res["overall"][f"{name}_vs_constant_velocity"] = {
                "ade_gain_pct": 100 * (1 - h["ade_m"] / cv["ade_m"]),
                "fde_gain_pct": 100 * (1 - h["fde_m"] / cv["fde_m"]),
            }
    rows = [{"trial": "ALL (pooled)", **_row(pooled)}] + [
        {"trial": n[:36], **_row(t)} for n, t in per_trial.items()
    ]
    text = (
        f"HuMIM vs baselines on the mocap CoM, ADE/FDE cm over {cfg.horizon} x {1000 * cfg.dt_s:.0f} ms, "
        "histories causal (the raw samples up to each step, velocity over the step before), futures the "
        "zero-phase truth, "
        f"{len(per_trial)} held-out trials{' (training trials included)' if include_training else ''}"
        + (
            "; humim_mocap: trained on mocap only; humim: then fine-tuned on the tracker's output (what the "
            "service runs, see the tracked table)"
            if mocap is not None
            else ""
        )
        + "\n"
        + format_table(rows)
    )
    files = [t.source for t in held]
    return res, files, text


def _row(tab: dict) -> dict:
    return {
        k: f"{100 * tab[m]['ade_m']:.2f}/{100 * tab[m]['fde_m']:.2f}"
        for k, m in (
            ("humim_mocap", "humim_mocap"),
            ("humim", "humim"),
            ("cv_state", "constant_velocity"),
            ("cv_step", "constant_velocity_last_step"),
            ("cv_2step", "constant_velocity_two_steps"),
            ("hold", "hold"),
        )  # fmt: skip
        if m in tab
    }


def eval_tracked(directory: Path, wdir: Path, include_training: bool = False) -> tuple[dict, str]:
    """HuMIM given the leg tracker's output on simulated scans of the held-out trials (every gait
    profile, seed 0), scored against the truth (`hilo.intention.tracked`): what the service faces.
    The mocap-only model (`humim_mocap`, when present) beside the fine-tuned one and the baselines."""
    from hilo.algorithms.walker_world.profiles import PROFILES
    from hilo.intention import tracked

    model, pkg = load_model(wdir, "humim", hm.build, hm.MODEL_NAME)
    mocap = load_mocap(wdir)
    cfg = model.cfg
    split = pkg.meta.get("training", {}).get("split", {})
    seen = set(split.get("train", [])) | set(split.get("val", []))
    trials = [t for t in idata.load_trials(directory) if include_training or t.meta["name"] not in seen]
    res, rows = {}, []
    for p in PROFILES:
        h, f = tracked.tracked_windows(trials, cfg.history, cfg.horizon, (p,), (0,))
        tab = {"humim": metrics.summary(forecast(model, h), f)}
        if mocap is not None:
            tab["humim_mocap"] = metrics.summary(forecast(mocap, h), f)
        tab["constant_velocity"] = metrics.summary(
            metrics.constant_velocity(h, cfg.horizon, cfg.dt_s, "state"), f
        )
        tab["constant_velocity_two_steps"] = metrics.summary(
            metrics.constant_velocity(h, cfg.horizon, cfg.dt_s, "diff2"), f
        )
        tab["hold"] = metrics.summary(metrics.hold(h, cfg.horizon), f)
        res[p] = tab
        rows.append({"profile": p, "windows": tab["humim"]["windows_count"], **{
            k: f"{100 * v['ade_m']:.2f}/{100 * v['fde_m']:.2f}" for k, v in tab.items()}})  # fmt: skip
    text = (
        f"HuMIM on the leg tracker's output (simulated scans of {len(trials)} held-out trials) against "
        f"the mocap truth, ADE/FDE cm over {cfg.horizon} x {1000 * cfg.dt_s:.0f} ms; the tracker's rollator "
        "preset was tuned on the trials of sample_00, sample_10 and sample_25 (WalkingEvalConfig.tune_groups), "
        "some of them among these\n" + format_table(rows)
    )
    return res, text


def _recording(track) -> str:
    """The ETH/UCY recording a raw track's file belongs to (its split's suffix off)."""
    return track.meta["file"].rsplit("_", 1)[0]


def ethucy_pedestrians(split: str) -> set[tuple[str, int]]:
    """(recording, pedestrian id) of every track in ethucy/raw/<split>/."""
    from hilo.data.paths import data_path

    return {
        (f.name.rsplit("_", 1)[0], t.ped_id)
        for f in sorted(data_path("ethucy", "raw", split).glob("*.txt"))
        for t in ethucy.load_file(f)
    }


def eval_coupling(directory: Path, wdir: Path, include_training: bool = False) -> tuple[dict, str] | None:
    """Coupling MAE by profile on held-out walking trials and ETH/UCY val tracks, beside holding."""
    from hilo.intention import coupling_data as cd
    from hilo.intention.train_coupling import ethucy_paths, mae

    try:
        model, pkg = load_model(wdir, "coupling", cm.build, cm.MODEL_NAME)
    except FileNotFoundError:
        return None
    cfg = model.cfg
    split = pkg.meta.get("split", {})
    seen = set(split.get("train", [])) | set(split.get("val", []))
    trials = [t for t in idata.load_trials(directory) if include_training or t.meta["name"] not in seen]
    eth, _ = ethucy_paths("val", ETHUCY_EVAL_TRACKS)
    # raw/val goes on where raw/train stops: a val track can continue a pedestrian of the training
    # files (20 of the 100 did; one of them among the coupling model's own training tracks)
    in_train = ethucy_pedestrians("train")
    eth = [t for t in eth if (_recording(t), t.meta["ped_id"]) not in in_train]
    res, rows = {}, []
    for corpus, paths in (("walking", trials), ("ethucy", eth)):
        res[corpus] = {}
        for p in cd.PROFILES:
            x, y = cd.coupling_windows(paths, [p], cfg.history, cfg.horizon, seeds=EVAL_SEEDS)
            m, h = mae(model, x, y), mae(None, x, y)
            res[corpus][p] = {"coupling": m, "hold": h}
            rows.append({
                "data": corpus, "profile": p, "windows": m["windows_count"],
                "sep_mae_cm": f"{100 * m['separation_mae_m']:.2f}", "sep_hold_cm": f"{100 * h['separation_mae_m']:.2f}",
                "bear_mae_deg": f"{np.degrees(m['bearing_mae_rad_ratio']):.2f}",
                "bear_hold_deg": f"{np.degrees(h['bearing_mae_rad_ratio']):.2f}",
            })  # fmt: skip
    text = (
        f"Coupling forecaster vs holding the last value, MAE over {cfg.horizon} steps "
        f"({len(trials)} held-out walking trials, {len(eth)} ETH/UCY val tracks of pedestrians not in raw/train, "
        f"seeds {list(EVAL_SEEDS)})\n" + format_table(rows)
    )
    return res, text


def eval_ethucy(directory: Path, wdir: Path) -> tuple[dict, list[str], str]:
    res, rows, files = {}, [], []
    for scene in ethucy.SCENES:
        tfiles = sorted((directory / scene / "test").glob("*.txt"))
        if not tfiles:
            raise cli_args.UsageError(
                f"--ethucy {directory}: no {scene}/test/*.txt (the leave-one-out layout: <scene>/train, <scene>/test)"
            )
        files += [str(f) for f in tfiles]
        try:
            model, pkg = load_model(wdir, f"humim_ethucy_{scene}", hm.build, hm.MODEL_NAME)
            if pkg.meta.get("test_scene") != scene:
                raise ValueError(
                    f"humim_ethucy_{scene} says it was trained for {pkg.meta.get('test_scene')!r}"
                )
            trained_on = {
                idata.recording(f)
                for f in pkg.meta.get("training", {}).get("split", {}).get("train_files", [])
            }
            if trained_on & {idata.recording(f) for f in tfiles}:
                raise ValueError(f"humim_ethucy_{scene} was trained on a test file of {scene}")
        except FileNotFoundError:
            model = None
        obs, pred = (model.cfg.history, model.cfg.horizon) if model is not None else (8, 12)
        h, f = idata.ethucy_benchmark_windows(tfiles, obs, pred)
        tab = {}
        if model is not None:
            tab["humim"] = metrics.summary(forecast(model, h), f)
        tab["constant_velocity"] = metrics.summary(
            metrics.constant_velocity(h, pred, ethucy.STEP_S, "diff"), f
        )
        res[scene] = tab
        rows.append({"scene": scene, "windows": tab["constant_velocity"]["windows_count"],
                     **{f"{k}_ade_fde_m": f"{tab[k]['ade_m']:.3f}/{tab[k]['fde_m']:.3f}" if k in tab else "-"
                        for k in ("humim", "constant_velocity")}})  # fmt: skip
    avg = {}
    for k in res[ethucy.SCENES[0]]:
        if all(k in res[s] for s in ethucy.SCENES):
            avg[k] = {m: float(np.mean([res[s][k][m] for s in ethucy.SCENES])) for m in ("ade_m", "fde_m")}
    res["average"] = avg
    rows.append({"scene": "AVERAGE", "windows": "",
                 **{f"{k}_ade_fde_m": f"{avg[k]['ade_m']:.3f}/{avg[k]['fde_m']:.3f}" if k in avg else "-"
                    for k in ("humim", "constant_velocity")}})  # fmt: skip
    text = "ETH/UCY leave-one-out, 8 observed / 12 predicted steps of 0.4 s, ADE/FDE m\n" + format_table(rows)
    return res, files, text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo eval prediction", description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--walking", type=cli_args.existing_dir, help="folder of pelvis-format CSV trials")
    g.add_argument("--ethucy", type=cli_args.existing_dir, help="the ethucy/ folder (leave-one-out layout)")
    ap.add_argument("--weights", type=cli_args.existing_dir, default=WEIGHTS_DIR)
    ap.add_argument("--include-training", action="store_true", help="also trials the models trained on")
    ap.add_argument("--no-coupling", action="store_true")
    ap.add_argument("--no-tracked", action="store_true", help="skip HuMIM on the tracker's output")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.walking is not None and not any(args.walking.glob("*.csv")):
        ap.error(f"--walking {args.walking}: no pelvis-format *.csv trials there")
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    torch.set_num_threads(1)
    if args.walking is not None:
        res, files, text = eval_walking(args.walking, args.weights, args.include_training)
        metrics_out = {"humim": res}
        if not args.no_tracked:
            metrics_out["humim_tracked"], t_text = eval_tracked(
                args.walking, args.weights, args.include_training
            )
            text += "\n\n" + t_text
        if not args.no_coupling:
            c = eval_coupling(args.walking, args.weights, args.include_training)
            if c is not None:
                metrics_out["coupling"] = c[0]
                text += "\n\n" + c[1]
            else:
                text += "\n\n(no coupling weights: coupling not evaluated)"
        cfg = {"mode": "walking", "dir": str(args.walking), "include_training": args.include_training}
    else:
        metrics_out, files, text = eval_ethucy(args.ethucy, args.weights)
        cfg = {"mode": "ethucy", "dir": str(args.ethucy)}
    wfiles = sorted(str(p) for p in Path(args.weights).glob("*.safetensors"))
    # one level of tables: `humim/overall/humim`, `humim/per_trial/<trial>/hold`, `humim_tracked/<profile>/humim`,
    # `coupling/<data>/<profile>/coupling`; ETH/UCY: `<scene>/humim`, `average/constant_velocity`
    emit(flatten_tables(metrics_out), run_info(cfg, files=files + wfiles), as_json=args.json, text=text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
