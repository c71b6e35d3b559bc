"""`hilo train humim|coupling`: train the intention models on the real data and write weights packages.

    hilo train humim [--optimizer adam|sgd|both] [--epochs N] [--out DIR] [--no-ethucy]
    hilo train humim --ethucy-loo [--scenes eth hotel ...]   # the 0.4 s benchmark variants
    hilo train humim --finetune-tracked [--init DIR] [--out DIR]   # then on the tracker's output
    hilo train coupling ...

HuMIM at 28 ms trains on the walking trials of the train split (`hilo.intention.data`: split by
trial, the test trials are never seen) plus, per epoch, as many windows again drawn from the
ETH/UCY tracks of `ethucy/raw/train/` resampled to 28 ms; the epoch kept is the one with the best
ADE on the validation trials. `--optimizer sgd` is the paper's recipe (SGD, lr 1e-4, weight decay
1e-4, MSE); `adam` (AdamW, lr 1e-3, weight decay 1e-4, cosine decay) is ours; `both` trains both,
reports them side by side and keeps the better on validation as `humim`.

The committed weights (`weights/`) come from: `hilo train humim --optimizer both --epochs 60`
(AdamW + MSE, then fine-tuned as below: humim; humim_sgd = the paper's recipe), `hilo train coupling --optimizer both
--epochs 12` and `hilo train humim --ethucy-loo --epochs 8 --loss ade` (humim_ethucy_<scene>).

`--finetune-tracked`: the paper trains on motion capture, then fine-tunes on tracking data. The
`--init` HuMIM is fine-tuned on windows whose history is the leg tracker's output on simulated
scans of the train trials (every gait profile, three draws) and of 60 ETH/UCY train tracks, and whose
future is the truth (`hilo.intention.tracked`), half of each epoch still mocap windows; the epoch is
chosen on the validation trials' tracked windows. It is written as `humim` (what the service loads),
the model it started from as `humim_mocap`. The committed `humim` is
`hilo train humim --optimizer both --epochs 60` then `hilo train humim --finetune-tracked`.
"""

from __future__ import annotations

import argparse
import copy
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from hilo.algorithms.walker_world.profiles import PROFILES
from hilo.core.cli_args import positive_int, torch_device, unwritable_dir
from hilo.core.report import sha256_file
from hilo.data import ethucy
from hilo.data.paths import data_path
from hilo.intention import data as idata
from hilo.intention import metrics
from hilo.models import humim as hm
from hilo.models import weights

log = logging.getLogger(__name__)

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


@dataclass
class TrainConfig:
    optimizer: str = "adam"  # "sgd": the paper's recipe; "adam": AdamW, which converges in minutes
    lr: float | None = None  # None: 1e-4 for sgd (paper), 1e-3 for adam (the usual Adam default)
    weight_decay: float = 1e-4  # paper
    epochs: int = 80  # minutes on 2 CPU cores; the best validation epoch is kept
    batch: int = 64  # small batches: only ~1,500 walking windows per epoch
    mirror: bool = True  # mirror half of each batch across the walking direction (left/right sway)
    ethucy_ratio: float = 1.0  # ETH/UCY windows drawn per epoch, per walking training window
    scale_aug: float = 0.0  # ETH/UCY: scale each window's positions and velocities by exp(U(-a, a)):
    # scenes walk at different speeds (and biwi_eth's steps are really 0.667 s), so it should not matter
    loss: str = "mse"  # "mse": the paper's, on all four state features; "ade": mean position error
    # (Euclidean, what ADE measures) + 0.1 x MSE on the velocities
    seed: int = 0
    device: str = "auto"  # CUDA when present

    def resolved_lr(self) -> float:
        if self.lr is not None:
            return self.lr
        return 1e-4 if self.optimizer == "sgd" else 1e-3


def pick_device(name: str = "auto") -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def mirror(hist: torch.Tensor, fut: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mirror the rows in `mask` across the x axis of the window frame (y, vy -> -y, -vy)."""
    sign = torch.ones(hist.shape[0], 1, 4, dtype=hist.dtype, device=hist.device)
    sign[mask, :, 1] = -1.0
    sign[mask, :, 3] = -1.0
    return hist * sign, fut * sign


def fit_normalisation(model: hm.HuMIM, hist: np.ndarray, fut: np.ndarray) -> None:
    """Input and output scales from the training windows, in the network's own frame."""
    model.set_normalisation(np.ones(4), np.ones(4))
    with torch.no_grad():
        h = torch.as_tensor(hist, dtype=torch.float32)
        f = torch.as_tensor(fut, dtype=torch.float32)
        feat, *_ = model.canonical(h)
        tgt = model.canonical_target(h, f)
    in_scale = feat.reshape(-1, 4).std(0).numpy()
    out_scale = tgt.reshape(-1, 4).std(0).numpy()
    model.set_normalisation(in_scale, out_scale)


def evaluate(model: torch.nn.Module, hist: np.ndarray, fut: np.ndarray, device=None) -> dict[str, float]:
    device = device or next(model.parameters()).device
    model.eval()
    preds = []
    with torch.inference_mode():
        for i in range(0, len(hist), 4096):
            h = torch.as_tensor(hist[i : i + 4096], dtype=torch.float32, device=device)
            preds.append(model(h).cpu().numpy())
    return metrics.summary(np.concatenate(preds), fut)


def loss_fn(model: hm.HuMIM, hist: torch.Tensor, fut: torch.Tensor, kind: str = "mse") -> torch.Tensor:
    feat, *_ = model.canonical(hist)
    r, tgt = model.residual(feat), model.canonical_target(hist, fut)
    if kind == "mse":
        return torch.nn.functional.mse_loss(r, tgt)
    if kind == "ade":
        d = (r - tgt)[..., 0:2] * model.out_scale[0:2]
        pos = torch.sqrt((d**2).sum(-1) + 1e-12).mean() / model.out_scale[0:2].mean()
        return pos + 0.1 * torch.nn.functional.mse_loss(r[..., 2:4], tgt[..., 2:4])
    raise ValueError(f"loss {kind!r} unknown")


def fit(
    model: hm.HuMIM,
    train: tuple[np.ndarray, np.ndarray],
    val: tuple[np.ndarray, np.ndarray],
    cfg: TrainConfig,
    extra: tuple[np.ndarray, np.ndarray] | None = None,
    desc: str = "humim",
) -> dict:
    """Train `model` in place (MSE on the normalised residual); keep the best validation epoch.

    `extra`: a second corpus of which `cfg.ethucy_ratio * len(train)` windows are drawn per epoch."""
    device = pick_device(cfg.device)
    gen = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model.to(device)
    lr = cfg.resolved_lr()
    if cfg.optimizer == "sgd":
        opt = torch.optim.SGD(model.parameters(), lr=lr, weight_decay=cfg.weight_decay)
    elif cfg.optimizer == "adam":
        opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=cfg.weight_decay)
    else:
        raise ValueError(f"optimizer {cfg.optimizer!r} unknown")
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(cfg.epochs, 1))
    th, tf = (torch.as_tensor(a, dtype=torch.float32) for a in train)
    eh = ef = None
    if extra is not None and len(extra[0]) and cfg.ethucy_ratio > 0:
        eh, ef = (torch.as_tensor(a, dtype=torch.float32) for a in extra)
    n_extra = int(round(cfg.ethucy_ratio * len(th))) if eh is not None else 0
    best = {"val_ade_m": math.inf}
    best_state = copy.deepcopy(model.state_dict())
    curve = []
    t0 = time.monotonic()
    bar = tqdm(range(cfg.epochs), desc=desc, file=sys.stderr, leave=False, disable=None)
    for epoch in bar:
        model.train()
        h, f = th, tf
        if n_extra:
            pick = torch.as_tensor(rng.choice(len(eh), size=min(n_extra, len(eh)), replace=False))
            h, f = torch.cat([h, eh[pick]]), torch.cat([f, ef[pick]])
        order = torch.randperm(len(h), generator=gen)
        total, count = 0.0, 0
        for i in range(0, len(h), cfg.batch):
            idx = order[i : i + cfg.batch]
            hb, fb = h[idx].to(device), f[idx].to(device)
            if cfg.mirror:
                hb, fb = mirror(hb, fb, torch.rand(len(idx), generator=gen).to(device) < 0.5)
            if cfg.scale_aug > 0:
                k = torch.exp((2 * torch.rand(len(idx), 1, 1, generator=gen) - 1) * cfg.scale_aug).to(device)
                hb, fb = hb * k, fb * k
            loss = loss_fn(model, hb, fb, cfg.loss)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        sched.step()
        v = evaluate(model, *val, device=device)
        row = {
            "epoch": epoch,
            "train_loss": total / max(count, 1),
            "val_ade_m": v["ade_m"],
            "val_fde_m": v["fde_m"],
        }
        curve.append(row)
        bar.set_postfix(loss=f"{row['train_loss']:.4f}", val_ade_cm=f"{100 * v['ade_m']:.2f}")
        if v["ade_m"] < best["val_ade_m"]:
            best = dict(row)
            best_state = copy.deepcopy(model.state_dict())
    model.load_state_dict(best_state)
    model.to("cpu").eval()
    return {"best": best, "curve": curve, "train_s": time.monotonic() - t0, "lr": lr, "config": asdict(cfg)}


def data_hashes(files) -> dict[str, str]:
    return {str(Path(f).name): sha256_file(f) for f in sorted({str(f) for f in files})}


# -- HuMIM at 28 ms on the walking trials ------------------------------------------------------
def walking_corpus(mcfg: hm.HuMIMConfig, use_ethucy: bool = True):
    split = idata.walking_split()
    h, t = mcfg.history, mcfg.horizon
    train = idata.stack_windows(split.train, h, t)
    val = idata.stack_windows(split.val, h, t)
    test = idata.stack_windows(split.test, h, t)
    files = [tr.source for tr in split.train + split.val]
    extra = None
    if use_ethucy:
        tracks, efiles = idata.ethucy_walking("train")
        extra = idata.stack_windows(tracks, h, t, stride=4)  # neighbouring windows are near copies
        files += [str(f) for f in efiles]
    return split, train, val, test, extra, files


def train_humim(
    cfg: TrainConfig, mcfg: hm.HuMIMConfig | None = None, use_ethucy: bool = True, corpus=None
) -> tuple[hm.HuMIM, dict]:
    mcfg = mcfg or hm.HuMIMConfig()
    split, train, val, test, extra, files = corpus or walking_corpus(mcfg, use_ethucy)
    torch.manual_seed(cfg.seed)
    model = hm.HuMIM(mcfg)
    fit_normalisation(model, *train)
    res = fit(model, train, val, cfg, extra=extra, desc=f"humim {cfg.optimizer}")
    res["val"] = evaluate(model, *val)
    res["test"] = evaluate(model, *test)
    cv = metrics.summary(metrics.constant_velocity(test[0], mcfg.horizon, mcfg.dt_s), test[1])
    res["test_constant_velocity"] = cv
    res["split"] = {
        "train": [t.meta["name"] for t in split.train],
        "val": [t.meta["name"] for t in split.val],
        "test": [t.meta["name"] for t in split.test],
        "train_windows_count": int(len(train[0])),
        "ethucy_windows_count": int(len(extra[0])) if extra is not None else 0,
    }
    res["files"] = files
    return model, res


def package(
    model: torch.nn.Module, name: str, res: dict, extra_meta: dict | None = None
) -> weights.WeightsPackage:
    m = {f"{part}_{k}": res[part][k] for part in ("val", "test") if part in res for k in ("ade_m", "fde_m")}
    meta = {
        "training": {k: v for k, v in res.items() if k not in ("files", "curve")},
        "curve": [{k: round(float(v), 6) for k, v in r.items()} for r in res["curve"]],
        "data_sha256": data_hashes(res["files"]),
        **(extra_meta or {}),
    }
    return weights.pack(name, model.cfg.architecture(), model.state_dict(), version=1, metrics=m, meta=meta)


def cmd_humim(args) -> int:
    out = Path(args.out)
    mcfg = hm.HuMIMConfig(history=args.history, hidden=args.hidden, fc=args.hidden)
    if args.finetune_tracked:
        return finetune_tracked(args, out)
    corpus = walking_corpus(mcfg, use_ethucy=not args.no_ethucy)
    opts = ["sgd", "adam"] if args.optimizer == "both" else [args.optimizer]
    results = {}
    for o in opts:
        cfg = TrainConfig(optimizer=o, epochs=args.epochs, seed=args.seed, device=args.device, loss=args.loss)
        model, res = train_humim(cfg, mcfg, corpus=corpus)
        results[o] = (model, res)
        log.info("humim %s: val ADE %.2f cm, test ADE/FDE %.2f/%.2f cm (CV %.2f/%.2f) in %.0f s", o,
                 100 * res["val"]["ade_m"], 100 * res["test"]["ade_m"], 100 * res["test"]["fde_m"],
                 100 * res["test_constant_velocity"]["ade_m"], 100 * res["test_constant_velocity"]["fde_m"],
                 res["train_s"])  # fmt: skip
    side = {
        o: {"val": r["val"], "test": r["test"], "train_s": r["train_s"], "lr": r["lr"]}
        for o, (_, r) in results.items()
    }
    best = min(results, key=lambda o: results[o][1]["val"]["ade_m"])
    for o, (model, res) in results.items():
        pkg = package(model, hm.MODEL_NAME, res, {"optimizers_compared": side, "chosen": best})
        weights.save(pkg, out, name=f"humim_{o}" if (len(results) > 1 and o != best) else "humim")
    lines = ["optimizer  val ADE/FDE cm   test ADE/FDE cm   test CV ADE/FDE cm   train s"]
    for o, (_, r) in results.items():
        cv = r["test_constant_velocity"]
        lines.append(
            f"{o:9s}  {100 * r['val']['ade_m']:.2f}/{100 * r['val']['fde_m']:.2f}       "
            f"{100 * r['test']['ade_m']:.2f}/{100 * r['test']['fde_m']:.2f}        "
            f"{100 * cv['ade_m']:.2f}/{100 * cv['fde_m']:.2f}           {r['train_s']:.0f}"
        )
    print("\n".join(lines) + f"\nkept as humim: {best} -> {out}")
    return 0


@dataclass
class FinetuneConfig:
    """Fine-tuning on the tracker's output in simulation (`hilo.intention.tracked`)."""

    profiles: tuple[str, ...] = PROFILES  # every mobility class
    seeds: tuple[int, ...] = (0, 1, 2)  # draws of profile randomness and laser noise per train trial
    ethucy_tracks: int = 60  # ETH/UCY train tracks scanned too (long, curving paths; normal profile)
    # 80: what every committed humim was fine-tuned with. It read 20 here, but `hilo train humim` filled
    # in the from-scratch default (80) before fine-tuning saw it; the recipe is kept as measured.
    epochs: int = 80
    lr: float = 3e-4  # a third of the from-scratch rate: adapt, do not relearn
    clean_ratio: float = 1.0  # mocap windows drawn per tracked window each epoch, so it keeps what it learnt
    seed: int = 0


def tracked_corpus(mcfg: hm.HuMIMConfig, fcfg: FinetuneConfig):
    """Tracked windows of the train trials (every profile and seed) and of some ETH/UCY train tracks;
    of the val and test trials (every profile, seed 0) for choosing the epoch and reporting."""
    from hilo.intention import tracked

    split = idata.walking_split()
    h, t = mcfg.history, mcfg.horizon
    train = tracked.tracked_windows(
        split.train, h, t, fcfg.profiles, fcfg.seeds, desc="tracking train trials"
    )
    tracks, _ = idata.ethucy_walking("train")
    pick = np.random.default_rng(fcfg.seed).choice(
        len(tracks), min(fcfg.ethucy_tracks, len(tracks)), replace=False
    )
    eth = tracked.tracked_windows([tracks[i] for i in sorted(pick)], h, t, ("normal",), (0,), stride=2,
                                  desc="tracking ETH/UCY tracks")  # fmt: skip
    train = (np.concatenate([train[0], eth[0]]), np.concatenate([train[1], eth[1]]))
    val = tracked.tracked_windows(split.val, h, t, fcfg.profiles, (0,), desc="tracking val trials")
    test = tracked.tracked_windows(split.test, h, t, fcfg.profiles, (0,), desc="tracking test trials")
    return split, train, val, test


def finetune_tracked(args, out: Path) -> int:
    """Fine-tune the `--init` HuMIM on tracked windows; write it as `humim` and the mocap-only model
    it started from as `humim_mocap`, with both measured on tracked and on mocap test windows."""
    pkg = weights.load(args.init, "humim")
    model = weights.verify(pkg, hm.build, expected_model=hm.MODEL_NAME)
    start = copy.deepcopy(model)
    mcfg = model.cfg
    fcfg = FinetuneConfig(seed=args.seed, epochs=args.epochs or FinetuneConfig.epochs)
    split, train, val, test = tracked_corpus(mcfg, fcfg)
    _, clean_train, _, clean_test, clean_extra, files = walking_corpus(mcfg, use_ethucy=True)
    clean = (
        np.concatenate([clean_train[0], clean_extra[0]]),
        np.concatenate([clean_train[1], clean_extra[1]]),
    )
    cfg = TrainConfig(optimizer="adam", epochs=fcfg.epochs, lr=fcfg.lr, ethucy_ratio=fcfg.clean_ratio,
                      seed=fcfg.seed, device=args.device)  # fmt: skip
    res = fit(model, train, val, cfg, extra=clean, desc="humim finetune on tracked")
    h, dt = mcfg.horizon, mcfg.dt_s
    table = {
        "tracked_test": {
            "humim_mocap": evaluate(start, *test),
            "humim_finetuned": evaluate(model, *test),
            "constant_velocity": metrics.summary(metrics.constant_velocity(test[0], h, dt, "state"), test[1]),
            "constant_velocity_two_steps": metrics.summary(metrics.constant_velocity(test[0], h, dt, "diff2"), test[1]),
        },
        "mocap_test": {
            "humim_mocap": evaluate(start, *clean_test),
            "humim_finetuned": evaluate(model, *clean_test),
            "constant_velocity": metrics.summary(metrics.constant_velocity(clean_test[0], h, dt, "state"), clean_test[1]),
        },
    }  # fmt: skip
    res["val"] = evaluate(model, *val)
    res["test"] = table["tracked_test"]["humim_finetuned"]
    res["compared"] = table
    res["split"] = dict(pkg.meta.get("training", {}).get("split", {}))
    res["split"]["tracked_train_windows_count"] = int(len(train[0]))
    res["finetune"] = asdict(fcfg)
    res["files"] = files
    extra = {"finetuned_from": pkg.sha256, "input": "leg tracker on simulated scans (hilo.intention.tracked)"}
    weights.save(pkg, out, name="humim_mocap")
    weights.save(package(model, hm.MODEL_NAME, res, extra), out, name="humim")
    lines = ["HuMIM fine-tuned on the tracker's output; ADE/FDE cm over held-out test trials"]
    for part, tab in table.items():
        lines.append(f"  {part:12s} " + "   ".join(
            f"{k} {100 * v['ade_m']:.2f}/{100 * v['fde_m']:.2f}" for k, v in tab.items()))  # fmt: skip
    lines.append(
        f"trained on {len(train[0])} tracked windows in {res['train_s']:.0f} s -> {out} (humim, humim_mocap)"
    )
    print("\n".join(lines))
    return 0


# -- HuMIM at 0.4 s for the ETH/UCY leave-one-out benchmark -------------------------------------
ETHUCY_ARCH = hm.HuMIMConfig(history=8, horizon=12, dt_s=ethucy.STEP_S, fc=64, hidden=64)


def train_ethucy_scene(scene: str, cfg: TrainConfig, mcfg: hm.HuMIMConfig = ETHUCY_ARCH):
    """Train on `<scene>/train/` (the other four scenes' train files), pick the epoch on
    `<scene>/val/`; the test scene is never read."""
    tr_files = ethucy.split_files(scene, "train")
    va_files = ethucy.split_files(scene, "val")
    test_rec = {idata.recording(p) for p in ethucy.split_files(scene, "test")}
    if any(idata.recording(f) in test_rec for f in tr_files + va_files):
        raise RuntimeError(f"{scene}: a test recording is among the train/val files")
    train = idata.ethucy_benchmark_windows(tr_files, mcfg.history, mcfg.horizon)
    val = idata.ethucy_benchmark_windows(va_files, mcfg.history, mcfg.horizon)
    torch.manual_seed(cfg.seed)
    model = hm.HuMIM(mcfg)
    fit_normalisation(model, *train)
    res = fit(model, train, val, cfg, desc=f"humim ethucy {scene}")
    res["val"] = evaluate(model, *val)
    res["files"] = [str(f) for f in tr_files + va_files]
    res["split"] = {"test_scene": scene, "train_files": [Path(f).name for f in tr_files],
                    "train_windows_count": int(len(train[0]))}  # fmt: skip
    return model, res


def cmd_ethucy(args) -> int:
    out = Path(args.out)
    for scene in args.scenes:
        cfg = TrainConfig(optimizer=args.optimizer if args.optimizer != "both" else "adam", epochs=args.epochs,
                          batch=256, ethucy_ratio=0.0, seed=args.seed, device=args.device, loss=args.loss,
                          scale_aug=args.scale_aug)  # fmt: skip
        model, res = train_ethucy_scene(scene, cfg)
        pkg = package(model, hm.MODEL_NAME, res, {"benchmark": "ethucy leave-one-out", "test_scene": scene})
        weights.save(pkg, out, name=f"humim_ethucy_{scene}")
        print(f"{scene}: val ADE/FDE {res['val']['ade_m']:.3f}/{res['val']['fde_m']:.3f} m "
              f"({res['split']['train_windows_count']} windows, {res['train_s']:.0f} s)")  # fmt: skip
    return 0


#: Options `hilo train coupling` has no use for (its model's sizes are CouplingConfig's), and those one
#: mode of `hilo train humim` ignores: given anyway, they are refused rather than silently dropped.
_NOT_FOR_COUPLING = ("history", "hidden", "no_ethucy", "ethucy_loo", "scenes", "finetune_tracked", "init",
                     "loss", "scale_aug")  # fmt: skip
_NOT_FOR_FINETUNE = (
    "history",
    "hidden",
    "no_ethucy",
    "ethucy_loo",
    "scenes",
    "loss",
    "scale_aug",
    "optimizer",
)
_NOT_FOR_ETHUCY_LOO = ("history", "hidden", "no_ethucy", "finetune_tracked", "init")


def _refuse_options_that_do_nothing(ap: argparse.ArgumentParser, args) -> None:
    if args.model == "coupling":
        mode, unused = "the coupling model (its sizes are CouplingConfig's)", _NOT_FOR_COUPLING
    elif args.finetune_tracked:
        mode, unused = "--finetune-tracked (the sizes and corpus are --init's)", _NOT_FOR_FINETUNE
    elif args.ethucy_loo:
        mode, unused = "--ethucy-loo (the benchmark's own sizes)", _NOT_FOR_ETHUCY_LOO
    else:
        return
    given = [k for k in unused if getattr(args, k) != ap.get_default(k)]
    if given:
        ap.error(f"{mode} does not use " + ", ".join("--" + k.replace("_", "-") for k in given))


def _check_init(ap: argparse.ArgumentParser, init: str) -> None:
    """--finetune-tracked starts from a motion-capture HuMIM: the README's second step, run again on
    the committed folder (whose humim is fine-tuned already), fine-tuned it twice and saved the
    fine-tuned model as humim_mocap."""
    try:
        pkg = weights.load(init, "humim")
    except (OSError, ValueError) as e:
        ap.error(f"--init {init}: no humim weights to fine-tune ({e})")
    if pkg.meta.get("finetuned_from"):
        ap.error(
            f"--init {init}: its humim is fine-tuned already (from {str(pkg.meta['finetuned_from'])[:12]}); "
            "train the motion-capture model first (hilo train humim --optimizer both --epochs 60)"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])  # prog: the command as typed
    ap.add_argument("model", choices=["humim", "coupling"])
    ap.add_argument("--optimizer", choices=["adam", "sgd", "both"], default="both")
    ap.add_argument("--epochs", type=positive_int, default=None)
    ap.add_argument("--history", type=positive_int, default=hm.HuMIMConfig.history)
    ap.add_argument("--hidden", type=positive_int, default=hm.HuMIMConfig.hidden)
    ap.add_argument("--out", default=str(WEIGHTS_DIR))
    ap.add_argument("--no-ethucy", action="store_true", help="walking trials only")
    ap.add_argument("--ethucy-loo", action="store_true", help="train the 0.4 s ETH/UCY benchmark variants")
    ap.add_argument("--scenes", nargs="+", default=list(ethucy.SCENES))
    ap.add_argument(
        "--finetune-tracked",
        action="store_true",
        help="fine-tune --init on the tracker's output in simulation",
    )
    ap.add_argument("--init", default=str(WEIGHTS_DIR), help="weights folder to fine-tune from")
    ap.add_argument("--loss", choices=["mse", "ade"], default="mse")
    ap.add_argument("--scale-aug", type=float, default=0.0, help="ETH/UCY: log-uniform speed scaling")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", type=torch_device, default="auto")
    ap.add_argument(
        "--threads", type=positive_int, default=1, help="torch CPU threads (1: fastest on shared cores)"
    )
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    _refuse_options_that_do_nothing(ap, args)
    if why := unwritable_dir(args.out):
        ap.error(f"--out {why}")
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr)
    torch.set_num_threads(args.threads)
    if args.finetune_tracked:  # a bad --init is the user's to fix whether the data is here or not
        _check_init(ap, args.init)
    data_path()  # fail early, with the places looked, when the data is absent (hilo: exit 2)
    if args.model == "coupling":
        from hilo.intention import train_coupling

        return train_coupling.main_args(args)
    if args.ethucy_loo:
        args.epochs = args.epochs or 30
        return cmd_ethucy(args)
    if not args.finetune_tracked:  # fine-tuning takes FinetuneConfig.epochs unless --epochs is given
        args.epochs = args.epochs or TrainConfig.epochs
    return cmd_humim(args)


if __name__ == "__main__":
    raise SystemExit(main())
