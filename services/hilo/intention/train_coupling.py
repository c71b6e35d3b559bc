"""`hilo train coupling`: the coupling parameters forecaster on the reference rollator of the
simulated world, over every gait profile (`hilo.intention.coupling_data`).

Data (split by path, never by window): the walking train trials (`hilo.intention.data`) under
normal/slow/ataxic/freezing (seeds 0-4 for the random profiles, every window) and 150 ETH/UCY tracks of
`ethucy/raw/train/` (28 ms, smoothed) under each profile (seeds 0-2, every 4th window, at most
30,000); the epoch is chosen on the walking
validation trials. Held out for `hilo eval prediction`: the walking test trials and the tracks of
`ethucy/raw/val/`. Optimisers as for HuMIM (`--optimizer sgd` is the paper's recipe).
"""

from __future__ import annotations

import copy
import logging
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from hilo.algorithms.walker_world.reference import ReferenceConfig
from hilo.intention import coupling_data as cd
from hilo.intention import data as idata
from hilo.intention.train import TrainConfig, data_hashes, pick_device
from hilo.models import coupling as cm
from hilo.models import weights

log = logging.getLogger(__name__)

TRAIN_SEEDS = (0, 1, 2)  # three draws of each random profile per ETH/UCY path
WALKING_SEEDS = (0, 1, 2, 3, 4)  # five per walking trial: the real gait is the scarcer data
ETHUCY_TRACKS = 150  # tracks of raw/train used (of ~1,600): building the set stays under a minute
MAX_ETHUCY_WINDOWS = 30_000  # a random subset beyond this: neighbouring windows are near copies


def ethucy_paths(split: str, n: int, seed: int = 0):
    tracks, files = idata.ethucy_walking(split, min_duration_s=3.0)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(tracks), size=min(n, len(tracks)), replace=False)
    return [tracks[i] for i in sorted(pick)], files


def mae(model: cm.CouplingForecaster | None, x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """MAE of separation and bearing over the horizon; `model` None: hold the last value. The bearing
    MAE is in radians, named `_rad_ratio` (a radian is the ratio arc / radius; the report convention
    has no `_rad` suffix)."""
    if model is None:
        pred = np.repeat(x[:, -1:, 0:2], y.shape[1], axis=1)
    else:
        model.eval()
        with torch.inference_mode():
            dev = next(model.parameters()).device
            pred = np.concatenate(
                [model(torch.as_tensor(x[i : i + 8192], dtype=torch.float32, device=dev)).cpu().numpy()
                 for i in range(0, len(x), 8192)]
            )  # fmt: skip
    err = np.abs(pred - y)
    return {
        "separation_mae_m": float(err[..., 0].mean()),
        "bearing_mae_rad_ratio": float(err[..., 1].mean()),
        "windows_count": int(len(x)),
    }


def fit_normalisation(model: cm.CouplingForecaster, x: np.ndarray, y: np.ndarray) -> None:
    model.set_normalisation(np.zeros(4), np.ones(4), np.ones(2))
    with torch.no_grad():
        xt = torch.as_tensor(x, dtype=torch.float32)
        f = model.features(xt).reshape(-1, 4)
        tgt = model.target(xt, torch.as_tensor(y, dtype=torch.float32)).reshape(-1, 2)
    model.set_normalisation(f.mean(0).numpy(), f.std(0).numpy(), tgt.std(0).numpy())


def fit(model, train, val, cfg: TrainConfig, desc: str = "coupling") -> dict:
    device = pick_device(cfg.device)
    gen = torch.Generator().manual_seed(cfg.seed)
    model.to(device)
    lr = cfg.resolved_lr()
    if cfg.optimizer == "sgd":
        opt = torch.optim.SGD(model.parameters(), lr=lr, weight_decay=cfg.weight_decay)
    else:
        opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(cfg.epochs, 1))
    x, y = (torch.as_tensor(a, dtype=torch.float32) for a in train)
    best, best_state, curve, t0 = (
        {"val_score": math.inf},
        copy.deepcopy(model.state_dict()),
        [],
        time.monotonic(),
    )
    hold = mae(None, *val)
    for epoch in tqdm(range(cfg.epochs), desc=desc, file=sys.stderr, leave=False, disable=None):
        model.train()
        order = torch.randperm(len(x), generator=gen)
        total = 0.0
        for i in range(0, len(x), cfg.batch):
            idx = order[i : i + cfg.batch]
            xb, yb = x[idx].clone(), y[idx].clone()
            if cfg.mirror:  # left/right mirror: bearing and heading change sign
                m = torch.rand(len(idx), generator=gen) < 0.5
                xb[m, :, 1] *= -1
                xb[m, :, 3] *= -1
                yb[m, :, 1] *= -1
            xb, yb = xb.to(device), yb.to(device)
            loss = torch.nn.functional.mse_loss(model.residual(xb), model.target(xb, yb))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        v = mae(model, *val)
        # one score for both parameters: each MAE relative to holding the last value
        score = (
            v["separation_mae_m"] / hold["separation_mae_m"]
            + v["bearing_mae_rad_ratio"] / hold["bearing_mae_rad_ratio"]
        )
        row = {"epoch": epoch, "train_loss": total / len(x), "val_score": score, **v}
        curve.append(row)
        if score < best["val_score"]:
            best, best_state = dict(row), copy.deepcopy(model.state_dict())
    model.load_state_dict(best_state)
    model.to("cpu").eval()
    return {"best": best, "curve": curve, "train_s": time.monotonic() - t0, "lr": lr, "config": asdict(cfg)}


def corpus(mcfg: cm.CouplingConfig, n_ethucy: int = ETHUCY_TRACKS):
    split = idata.walking_split()
    h, t = mcfg.history, mcfg.horizon
    eth, efiles = ethucy_paths("train", n_ethucy)
    # walking: every window, more profile draws; ETH/UCY (longer, smoother paths): every 4th window,
    # capped, so the real gait (sway, strides) is not drowned by the smooth tracks
    walk = cd.coupling_windows(split.train, cd.PROFILES, h, t, seeds=WALKING_SEEDS, stride=1)
    ex, ey = cd.coupling_windows(eth, cd.PROFILES, h, t, seeds=TRAIN_SEEDS, stride=4)
    if len(ex) > MAX_ETHUCY_WINDOWS:
        pick = np.sort(np.random.default_rng(0).choice(len(ex), MAX_ETHUCY_WINDOWS, replace=False))
        ex, ey = ex[pick], ey[pick]
    train = (np.concatenate([walk[0], ex]), np.concatenate([walk[1], ey]))
    val = cd.coupling_windows(split.val, cd.PROFILES, h, t, seeds=TRAIN_SEEDS)
    files = [tr.source for tr in split.train + split.val] + [str(f) for f in efiles]
    log.info("coupling corpus: %d walking + %d ETH/UCY windows", len(walk[0]), len(ex))
    return split, train, val, files


def main_args(args) -> int:
    out = Path(args.out)
    mcfg = cm.CouplingConfig()
    split, train, val, files = corpus(mcfg)
    log.info("coupling: %d train windows, %d val windows", len(train[0]), len(val[0]))
    opts = ["sgd", "adam"] if args.optimizer == "both" else [args.optimizer]
    results = {}
    for o in opts:
        cfg = TrainConfig(
            optimizer=o, epochs=args.epochs or 30, batch=256, seed=args.seed, device=args.device
        )
        torch.manual_seed(cfg.seed)
        model = cm.CouplingForecaster(mcfg)
        fit_normalisation(model, *train)
        res = fit(model, train, val, cfg, desc=f"coupling {o}")
        res["val"] = mae(model, *val)
        res["val_hold"] = mae(None, *val)
        results[o] = (model, res)
    best = min(results, key=lambda o: results[o][1]["best"]["val_score"])
    side = {o: {"val": r["val"], "train_s": r["train_s"], "lr": r["lr"]} for o, (_, r) in results.items()}
    print("optimizer  val sep MAE cm (hold)   val bearing MAE deg (hold)   train s")
    for o, (model, res) in results.items():
        v, hd = res["val"], res["val_hold"]
        print(f"{o:9s}  {100 * v['separation_mae_m']:.2f} ({100 * hd['separation_mae_m']:.2f})"
              f"            {np.degrees(v['bearing_mae_rad_ratio']):.2f} ({np.degrees(hd['bearing_mae_rad_ratio']):.2f})"
              f"                 {res['train_s']:.0f}")  # fmt: skip
        meta = {
            "training": {k: v for k, v in res.items() if k != "curve"},
            "curve": [{k: round(float(v), 6) for k, v in r.items()} for r in res["curve"]],
            "split": {
                "train": [t.meta["name"] for t in split.train],
                "val": [t.meta["name"] for t in split.val],
                "test": [t.meta["name"] for t in split.test],
                "ethucy_train_tracks_count": ETHUCY_TRACKS,
                "profiles": list(cd.PROFILES),
                "seeds": list(TRAIN_SEEDS),
            },  # fmt: skip
            "data_sha256": data_hashes(files),
            # the targets are this reference rollator's separation and bearing (coupling_data)
            "reference": asdict(ReferenceConfig()),
            "optimizers_compared": side,
            "chosen": best,
        }
        m = {f"val_{k}": v for k, v in res["val"].items() if not k.endswith("_count")}
        pkg = weights.pack(
            cm.MODEL_NAME, mcfg.architecture(), model.state_dict(), version=1, metrics=m, meta=meta
        )
        weights.save(pkg, out, name="coupling" if o == best else f"coupling_{o}")
    print(f"kept as coupling: {best} -> {out}")
    return 0
