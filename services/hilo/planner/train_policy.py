"""`hilo train policy`: imitation learning of the follow policy (paper Sec. V-B / VI-C) on the
demonstrations of `hilo.planner.demonstrations`, and with `--table1` the paper's Table I.

Recipe (paper): L1 loss on (v, w), Adam, lr 1e-3, weight decay 1e-4, mini-batches of 512, lr divided
by 10 after half the epochs. Under a wall-time budget (`--budget-s`) the epochs are not known in
advance: the lr drops at half the budget instead (stated in the metadata). Losses are reported in
the units of the targets (mean of |v error| in m/s and |w error| in rad/s over all T steps), on the
training windows (the corrective copies of `DemoConfig.corrective_copies` included) and on the
held-out trials/tracks (the reference's own windows only).

Table I (`--table1`): every architecture of the paper (1LSTM, 2FC, 1FC+2LSTM, 2FC+1LSTM, 2FC+2LSTM)
at the paper's sizes and at smaller ones, each with the same wall-time budget and epoch cap on the
same data, with the planner's time per tick at N_s = 50 (one batched MC-dropout pass over N_s
sequences of T states, unicycle rollouts and costs; one thread). The policy is the paper's Fig. 5
architecture (2FC+2LSTM); the default is its size with the lowest train loss among those whose p99
tick fits `--tick-budget-ms` (`pick_default`: never chosen on the held-out walks, which are Table
II's too); the table names the lowest test loss of all rows too.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from hilo.core.cli_args import non_negative_int, positive_int, unwritable_dir
from hilo.models import weights
from hilo.models.policy import DEFAULT_LAYERS, FollowPolicy
from hilo.planner import demonstrations as D

log = logging.getLogger(__name__)

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
RESULTS_DIR = Path(__file__).resolve().parent / "results"  # where the committed Table I lives
CACHE_DIR = Path("/tmp/hilo-demos")

TABLE1 = (
    # (architecture, size label, layers); paper sizes from Table I, then smaller ones
    ("1LSTM", "paper", [["lstm", 512]]),
    ("2FC", "paper", [["fc", 1024], ["fc", 512]]),
    ("1FC+2LSTM", "paper", [["fc", 2048], ["lstm", 1024], ["lstm", 512]]),
    ("2FC+1LSTM", "paper", [["fc", 2048], ["fc", 1024], ["lstm", 512]]),
    ("2FC+2LSTM", "paper", [["fc", 2048], ["fc", 1024], ["lstm", 1024], ["lstm", 512]]),
    ("1LSTM", "small", [["lstm", 64]]),
    ("2FC", "small", [["fc", 128], ["fc", 64]]),
    ("1FC+2LSTM", "small", [["fc", 128], ["lstm", 64], ["lstm", 32]]),
    ("2FC+1LSTM", "small", [["fc", 128], ["fc", 64], ["lstm", 32]]),
    ("2FC+2LSTM", "mid", [["fc", 512], ["fc", 256], ["lstm", 256], ["lstm", 128]]),
    ("2FC+2LSTM", "small", [["fc", 128], ["fc", 64], ["lstm", 64], ["lstm", 32]]),
    ("2FC+2LSTM", "tiny", [["fc", 64], ["fc", 32], ["lstm", 32], ["lstm", 16]]),
)


def device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def load_demos(cfg: D.DemoConfig, cache: Path | None = CACHE_DIR, progress: bool = True):
    """(train, test) DemoSets, cached as npz under `cache` keyed by the demo config."""
    key = hashlib.sha256(json.dumps(D.config_dict(cfg), sort_keys=True, default=str).encode()).hexdigest()[
        :16
    ]
    out = []
    for split in ("train", "test"):
        f = cache / f"demos_{split}_{key}.npz" if cache else None
        if f is not None and f.exists():
            z = np.load(f, allow_pickle=False)
            out.append(D.DemoSet(z["X"], z["Y"], list(z["sources"]), list(z["files"])))
            continue
        ds = D.build_split(split, cfg, progress=progress)
        if f is not None:
            f.parent.mkdir(parents=True, exist_ok=True)
            np.savez(f, X=ds.X, Y=ds.Y, sources=np.array(ds.sources), files=np.array(ds.files))
        out.append(ds)
    return out[0], out[1]


@torch.no_grad()
def l1(
    model: FollowPolicy, X: torch.Tensor, Y: torch.Tensor, batch: int = 4096
) -> tuple[float, float, float]:
    """(mean L1 over v and w, mean |v err| m/s, mean |w err| rad/s), dropout off."""
    model.eval()
    s = torch.zeros(2, device=X.device)
    for i in range(0, len(X), batch):
        s += (model(X[i : i + batch]) - Y[i : i + batch]).abs().sum(dim=(0, 1))
    m = s / (len(X) * X.shape[1])
    return float(m.mean()), float(m[0]), float(m[1])


def train(
    layers,
    train_set: D.DemoSet,
    test_set: D.DemoSet,
    epochs: int = 30,
    budget_s: float | None = None,
    batch: int = 512,
    lr: float = 1e-3,
    weight_decay: float = 1e-4,
    seed: int = 0,
    max_test: int = 30000,
    progress: bool = True,
    desc: str = "train",
) -> tuple[FollowPolicy, dict]:
    """Train one policy; returns it (on CPU, eval mode) and its metrics."""
    from tqdm import tqdm

    torch.manual_seed(seed)
    dev = device()
    if dev.type == "cpu":
        # one thread: on a shared CPU, more threads spin against each other and run slower
        torch.set_num_threads(1)
    Xtr, Ytr = torch.as_tensor(train_set.X), torch.as_tensor(train_set.Y)
    rng = np.random.default_rng(seed)
    te = rng.permutation(len(test_set.X))[:max_test]
    Xte, Yte = torch.as_tensor(test_set.X[te]).to(dev), torch.as_tensor(test_set.Y[te]).to(dev)
    in_scale = Xtr.reshape(-1, Xtr.shape[-1]).std(dim=0).clamp_min(1e-3).tolist()
    out_scale = Ytr.reshape(-1, Ytr.shape[-1]).std(dim=0).clamp_min(1e-3).tolist()
    model = FollowPolicy(layers, input_scale=in_scale, output_scale=out_scale).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=weight_decay)
    Xtr, Ytr = Xtr.to(dev), Ytr.to(dev)
    n = len(Xtr)
    steps_per_epoch = math.ceil(n / batch)
    t0 = time.monotonic()
    dropped, done_epochs, steps = False, 0, 0
    history, lr_history = [], []  # mean loss and the learning rate each epoch ended with
    total = epochs * steps_per_epoch
    bar = tqdm(total=total, desc=desc, disable=not progress, file=sys.stderr, leave=False)
    for ep in range(epochs):
        if not dropped and (ep >= epochs / 2 or (budget_s and time.monotonic() - t0 >= budget_s / 2)):
            for g in opt.param_groups:
                g["lr"] = lr / 10
            dropped = True
        model.train()
        perm = torch.randperm(n, device=dev)
        run, out_of_time = 0.0, False
        for i in range(steps_per_epoch):
            idx = perm[i * batch : (i + 1) * batch]
            loss = (model(Xtr[idx]) - Ytr[idx]).abs().mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            run += float(loss.detach())
            steps += 1
            bar.update(1)
            if not dropped and budget_s and time.monotonic() - t0 >= budget_s / 2:
                for g in opt.param_groups:
                    g["lr"] = lr / 10
                dropped = True
            if budget_s and time.monotonic() - t0 >= budget_s:
                out_of_time = True
                break
        history.append(run / (i + 1))
        lr_history.append(opt.param_groups[0]["lr"])
        done_epochs = ep + (1 if not out_of_time else (i + 1) / steps_per_epoch)
        bar.set_postfix(loss=f"{history[-1]:.4f}")
        if out_of_time:
            break
    bar.close()
    wall = time.monotonic() - t0
    sub = rng.permutation(n)[:max_test]
    tr_l1, tr_v, tr_w = l1(model, Xtr[sub], Ytr[sub])
    te_l1, te_v, te_w = l1(model, Xte, Yte)
    model = model.cpu().eval()
    metrics = {
        "train_l1_cost": tr_l1,
        "test_l1_cost": te_l1,
        "train_v_mae_mps": tr_v,
        "train_w_mae_radps": tr_w,
        "test_v_mae_mps": te_v,
        "test_w_mae_radps": te_w,
        "epochs_count": float(done_epochs),
        "steps_count": float(steps),
        "train_wall_s": wall,
        "params_count": float(sum(p.numel() for p in model.parameters())),
    }
    return model, {
        "metrics": metrics,
        "loss_history": history,
        "lr_history": lr_history,
        "lr_dropped": dropped,
    }


def tick_times_ms(model: FollowPolicy, n_samples: int = 50, horizon: int = 10, reps: int = 50) -> np.ndarray:
    """The planner's time per policy_mpc tick (ms), one thread, on a fixed walking forecast."""
    from hilo.algorithms.planner import Planner, PlannerConfig

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        planner = Planner(PlannerConfig(mode="policy_mpc", n_samples=n_samples, horizon=horizon), model)
        model.eval()
        dt = 0.028
        states = np.array([[-0.6 + 1.0 * dt * (i + 1), 0.0, 1.0, 0.0] for i in range(horizon)])
        coupling = np.tile([0.6, 0.0], (horizon, 1))
        pose = np.zeros(3)
        for _ in range(3):
            planner.plan(pose, states, coupling)
        out = []
        for _ in range(reps):
            t0 = time.perf_counter()
            planner.plan(pose, states, coupling)
            out.append((time.perf_counter() - t0) * 1e3)
        return np.array(out)
    finally:
        torch.set_num_threads(threads)


def save_policy(
    model: FollowPolicy, info: dict, out_dir: Path, extra_meta: dict, name: str = "policy"
) -> Path:
    pkg = weights.pack("policy", model.architecture(), model.state_dict(), version=1, metrics=info["metrics"])
    pkg.meta = extra_meta
    return weights.save(pkg, out_dir, name)


def load_policy(directory: Path | str = WEIGHTS_DIR, name: str = "policy") -> FollowPolicy:
    """The committed policy, checked by `weights.verify`."""
    from hilo.models.policy import build

    return weights.verify(weights.load(directory, name), build, expected_model="policy")


def _data_meta(cfg: D.DemoConfig, tr: D.DemoSet, te: D.DemoSet) -> dict:
    from hilo.core.report import sha256_file

    files = sorted(set(tr.files) | set(te.files))
    return {
        "demonstrations": D.config_dict(cfg),
        "data_files": {f: sha256_file(f) for f in files},
        "train_windows": len(tr.X),
        "test_windows": len(te.X),
        "train_sources": len(tr.sources),
        "test_sources": len(te.sources),
    }


#: The policy's architecture is the paper's Fig. 5 (2 FC, 2 LSTM, FC): Table I compares the others, and
#: the default is the size of this one that the table picks.
POLICY_ARCH = "2FC+2LSTM"


def pick_default(rows: list[dict], tick_budget_ms: float) -> dict:
    """Mark and return the default among Table I's rows: the policy architecture's size with the lowest
    train L1 among those whose p99 tick fits the budget (the fastest of them if none fits). The choice
    never looks at the held-out walks: they are Table II's too."""
    own = [r for r in rows if r["arch"] == POLICY_ARCH] or rows
    fits = [r for r in own if r["tick_p99_ms"] <= tick_budget_ms]
    best = (
        min(fits, key=lambda r: r["metrics"]["train_l1_cost"])
        if fits
        else min(own, key=lambda r: r["tick_p99_ms"])
    )
    for r in rows:
        r["chosen"] = r is best
    return best


def table1_note(rows: list[dict], data_note: str, epochs: int, budget_s, tick_budget_ms: float) -> str:
    lowest = min(rows, key=lambda r: r["metrics"]["test_l1_cost"])
    fits = [r for r in rows if r["tick_p99_ms"] <= tick_budget_ms]
    return (
        f"Same data for all ({data_note}), same budget each: at most {epochs} epochs and {budget_s} s of wall "
        "time on this shared 2-core CPU (the paper's sizes get far fewer epochs within it). L1 = mean of |v "
        "err| (m/s) and |w err| (rad/s). Tick: the planner's policy_mpc time at N_s=50, T=10, one thread. "
        f"Default: the policy's architecture, the paper's Fig. 5 ({POLICY_ARCH}), at its size with the lowest "
        f"train L1 whose p99 tick is at most {tick_budget_ms} ms (chosen without the held-out walks, which are "
        "Table II's too). Of all rows, the lowest test L1 is "
        f"{lowest['arch']} {lowest['size']} ({lowest['metrics']['test_l1_cost']:.4f}); "
        f"{len(fits)} of {len(rows)} rows fit the tick budget."
    )


def _markdown(rows: list[dict], note: str) -> str:
    head = "| arch | size | hidden states | params | epochs | train L1 | test L1 | tick p50 (ms) | tick p99 (ms) |\n"
    head += "|---|---|---|---|---|---|---|---|---|\n"
    body = ""
    for r in rows:
        m = r["metrics"]
        hs = "[" + ", ".join(str(n) for _, n in r["layers"]) + "]"
        mark = " **(default)**" if r.get("chosen") else ""
        body += (
            f"| {r['arch']}{mark} | {r['size']} | {hs} | {int(m['params_count'])} | {m['epochs_count']:.1f} | "
            f"{m['train_l1_cost']:.4f} | {m['test_l1_cost']:.4f} | {r['tick_p50_ms']:.2f} | {r['tick_p99_ms']:.2f} |\n"
        )
    return "# Table I (reproduced): follow-policy architectures\n\n" + note + "\n\n" + head + body


def _parse_layers(ap: argparse.ArgumentParser, text: str) -> list[list]:
    """--layers as a layer stack FollowPolicy builds (checked on the meta device: no memory, no time)."""
    try:
        layers = json.loads(text)
        if not isinstance(layers, list) or not all(isinstance(x, list) and len(x) == 2 for x in layers):
            raise ValueError('a list of [kind, width] pairs, e.g. [["fc",128],["lstm",64]]')
        with torch.device("meta"):
            FollowPolicy(layers)
    except (ValueError, TypeError) as e:  # json's errors are ValueErrors; a width of null a TypeError
        ap.error(f"--layers {text!r}: {e}")
    return layers


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo train policy", description=__doc__.split("\n\n")[0])
    ap.add_argument("--table1", action="store_true", help="reproduce Table I and pick the default")
    ap.add_argument("--layers", default=None, help='JSON layer stack, e.g. [["fc",128],["lstm",64]]')
    ap.add_argument("--epochs", type=positive_int, default=30)
    ap.add_argument("--budget-s", type=float, default=None, help="wall-time budget per architecture")
    ap.add_argument(
        "--tick-budget-ms", type=float, default=8.0, help="p99 tick at N_s=50 (10 ms less headroom)"
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help=f"folder for the policy (default {WEIGHTS_DIR}) or, with --table1, the table (default {RESULTS_DIR})",
    )
    ap.add_argument("--cache", type=Path, default=CACHE_DIR)
    ap.add_argument("--max-ethucy-train", type=non_negative_int, default=D.DemoConfig.max_ethucy_train)
    ap.add_argument(
        "--max-test", type=positive_int, default=30000, help="held-out windows scored (random subset)"
    )
    ap.add_argument(
        "--input",
        choices=tuple(D.INPUT_SOURCES),
        default=D.DemoConfig.input,
        help="what the policy sees in its demonstrations: "
        + "; ".join(f"{k}: {v}" for k, v in D.INPUT_SOURCES.items()),
    )
    ap.add_argument(
        "--corrective-copies",
        type=non_negative_int,
        default=D.DemoConfig.corrective_copies,
        help="corrective copies of each training window, seen from a pose off the reference (DemoConfig)",
    )
    ap.add_argument("--corrective-along-std", type=float, default=D.DemoConfig.corrective_along_std_m)
    ap.add_argument("--corrective-heading-std", type=float, default=D.DemoConfig.corrective_heading_std_rad)
    ap.add_argument("--corrective-lateral-std", type=float, default=D.DemoConfig.corrective_lateral_std_m)
    ap.add_argument(
        "--corrective-gains",
        type=float,
        nargs=3,
        metavar=("K_X", "K_Y", "K_TH"),
        default=D.DemoConfig.corrective_gains,
        help="Kanayama gains of the 'tracking' labels (DemoConfig.corrective_gains)",
    )
    ap.add_argument(
        "--corrective-label",
        choices=("lag", "tracking"),
        default=D.DemoConfig.corrective_label,
        help="how corrective copies are labelled (DemoConfig.corrective_label)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-save", action="store_true")
    args = ap.parse_args(argv)
    if not all(g > 0 and math.isfinite(g) for g in args.corrective_gains):
        ap.error(f"--corrective-gains must be three positive numbers, got {args.corrective_gains}")
    if args.table1 and args.layers:
        ap.error("--layers trains one policy; --table1 trains the table's own architectures")
    if args.budget_s is not None and not (args.budget_s >= 0 and math.isfinite(args.budget_s)):
        ap.error(f"--budget-s must be a number of seconds >= 0 (0: none), got {args.budget_s}")
    if args.layers:
        args.layers = _parse_layers(ap, args.layers)  # before the demonstrations are built, not after
    if args.out is None:
        args.out = RESULTS_DIR if args.table1 else WEIGHTS_DIR
    for flag, folder, used in (("--out", args.out, not args.no_save), ("--cache", args.cache, True)):
        if used and (why := unwritable_dir(folder)):
            ap.error(f"{flag} {why}")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = D.DemoConfig(
        max_ethucy_train=args.max_ethucy_train,
        seed=args.seed,
        input=args.input,
        corrective_copies=args.corrective_copies,
        corrective_along_std_m=args.corrective_along_std,
        corrective_heading_std_rad=args.corrective_heading_std,
        corrective_lateral_std_m=args.corrective_lateral_std,
        corrective_label=args.corrective_label,
        corrective_gains=tuple(args.corrective_gains),
    )
    tr, te = load_demos(cfg, args.cache)
    print(
        f"demonstrations: {len(tr.X)} train windows from {len(tr.sources)} walks, {len(te.X)} test windows "
        f"from {len(te.sources)} held-out walks; input: {D.INPUT_SOURCES[cfg.input]}"
    )
    meta = _data_meta(cfg, tr, te)
    train_cfg = {
        "epochs": args.epochs,
        "budget_s": args.budget_s,
        "batch": 512,
        "lr": 1e-3,
        "weight_decay": 1e-4,
    }
    train_cfg["lr_schedule"] = (
        "lr / 10 at half the epochs, or at half the wall-time budget when that comes first"
    )
    if not args.table1:
        layers = args.layers or [list(x) for x in DEFAULT_LAYERS]
        model, info = train(
            layers,
            tr,
            te,
            args.epochs,
            args.budget_s,
            seed=args.seed,
            max_test=args.max_test,
            desc=str(layers),
        )
        tick = tick_times_ms(model)
        info["metrics"]["tick_p50_ms"] = float(np.percentile(tick, 50))
        info["metrics"]["tick_p99_ms"] = float(np.percentile(tick, 99))
        for k, v in info["metrics"].items():
            print(f"{k:22s} {v:.5g}")
        if not args.no_save:
            p = save_policy(model, info, args.out, {**meta, "training": {**train_cfg, **info}})
            print(f"saved {p}")
        return 0
    rows = []
    for arch, size, layers in TABLE1:
        model, info = train(
            layers,
            tr,
            te,
            args.epochs,
            args.budget_s,
            seed=args.seed,
            max_test=args.max_test,
            desc=f"{arch} {size}",
        )
        reps = 10 if info["metrics"]["params_count"] > 2e6 else 60
        tick = tick_times_ms(model, reps=reps)
        row = {
            "arch": arch,
            "size": size,
            "layers": layers,
            "metrics": info["metrics"],
            "tick_p50_ms": float(np.percentile(tick, 50)),
            "tick_p99_ms": float(np.percentile(tick, 99)),
        }
        rows.append(row)
        m = info["metrics"]
        print(
            f"{arch:10s} {size:6s} train {m['train_l1_cost']:.4f} test {m['test_l1_cost']:.4f} "
            f"epochs {m['epochs_count']:.1f} tick p50 {row['tick_p50_ms']:.2f} p99 {row['tick_p99_ms']:.2f} ms",
            flush=True,
        )
    best = pick_default(rows, args.tick_budget_ms)
    data_note = (
        f"{len(tr.X)} train windows / {len(tr.sources)} walks, {len(te.X)} test windows / "
        f"{len(te.sources)} held-out walks; input: {D.INPUT_SOURCES[cfg.input]}"
    )
    note = table1_note(rows, data_note, args.epochs, args.budget_s, args.tick_budget_ms)
    print(_markdown(rows, note))
    if not args.no_save:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "table1.json").write_text(
            json.dumps({"note": note, "train": train_cfg, "data": meta, "rows": rows}, indent=2) + "\n"
        )
        (args.out / "table1.md").write_text(_markdown(rows, note))
        print(
            f"saved {args.out / 'table1.json'} and table1.md; default: {best['arch']} {best['size']} {best['layers']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
