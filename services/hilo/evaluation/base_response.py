"""`hilo eval base-response FILE.mcap`: how the base answers its velocity commands, from a recording.

The model is the stepped base's (`walker_world.base.BaseConfig`): each command takes effect
`cmd_delay_s` after the scan it answers (its source stamp), the setpoint moves towards it under
`hilo drive`'s limits, and the velocity follows the setpoint through a first-order lag
`response_tau_s`. The two are fitted over a grid against the base's measured (v, w): the
simulator's ground truth when the recording has it (the robot's motion over each scan tick), else
`hilo drive`'s odometry (the wheels' encoder estimates), which a recording on the robot has. The
fitted pair is what `hilo eval following` gives its stepped base (`eval_following.LIVE_CMD_DELAY_S`,
`LIVE_RESPONSE_TAU_S`) and what `hilo planner`'s rollouts model (`PlannerConfig.response_delay_s`,
`response_tau_s`): measure it on the robot before trusting either there.

Simulated at 2 ms, a chunk of the grid at once (numpy over its points); the residual is the rms
difference of the model's velocity (its mean over each tick, for the truth) and the measured one
over the stretch from the first command to the last."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from hilo.algorithms.walker_world.base import BaseConfig
from hilo.core.report import emit, format_table, run_info

DEFAULT_DELAYS_S = tuple(np.round(np.arange(0.0, 0.0501, 0.005), 4))
DEFAULT_TAUS_S = tuple(np.round(np.arange(0.0, 0.1001, 0.005), 4))
SIM_STEP_S = 0.002


def simulate(
    cmd_t: np.ndarray, cmd: np.ndarray, t0: float, t1: float, points, base: BaseConfig, h=SIM_STEP_S
) -> tuple[np.ndarray, np.ndarray]:
    """(times (K,), velocities (G, K, 2)) of the model for each (delay, tau) in points, all at once,
    under `base`'s acceleration limits, from rest at t0 to t1, each velocity at the end of its
    substep. Commands cmd (N, 2) take effect at cmd_t + delay and hold until the next. (Not clipped to the drive's speed limits, as
    `walker_world.base` clips them: the planner's commands already lie within.)"""
    d = np.array([p[0] for p in points], float)
    tau = np.array([p[1] for p in points], float)
    a = np.where(tau > 0, 1.0 - np.exp(-h / np.where(tau > 0, tau, 1.0)), 1.0)
    starts = np.arange(t0, t1, h)  # each substep from its start, its velocity stamped at its end
    times = starts + h
    # index of the command in effect in each substep, per point: (G, K)
    idx = np.searchsorted(cmd_t, starts[None, :] - d[:, None], side="right") - 1
    target = np.where((idx >= 0)[..., None], cmd[np.clip(idx, 0, None)], 0.0)  # (G, K, 2)
    sp = np.zeros((len(d), 2))
    vel = np.zeros((len(d), 2))
    out = np.empty((len(d), len(times), 2))
    up = np.array([base.a_max_mps2, base.alpha_max_radps2]) * h
    down = np.array([base.d_max_mps2 or base.a_max_mps2, base.alpha_max_radps2]) * h
    for k in range(len(times)):
        step = target[:, k] - sp
        braking = step * sp < 0  # |v| falling: the drive's braking limit (w: the same either way)
        lim = np.where(braking, down, up)
        sp = sp + np.clip(step, -lim, lim)
        vel = vel + a[:, None] * (sp - vel)
        out[:, k] = vel
    return times, out


GRID_CHUNK = 16  # grid points simulated at once


def _residuals(cmd_t, cmd, meas_t, meas, window, points, base: BaseConfig) -> np.ndarray:
    """(len(points), 2) rms residuals of v and w of the model at each (delay, tau) in points."""
    times, vel = simulate(cmd_t, cmd, cmd_t[0] - 0.5, meas_t[-1] + SIM_STEP_S, points, base)
    if window is None:
        pred = np.stack([np.stack([np.interp(meas_t, times, g[:, k]) for k in range(2)], 1) for g in vel])
    else:  # mean over the window: difference of the running integral
        csum = np.cumsum(vel, axis=1) * SIM_STEP_S
        i1 = np.clip(np.searchsorted(times, meas_t) - 1, 0, len(times) - 1)
        i0 = np.clip(np.searchsorted(times, meas_t - window) - 1, 0, len(times) - 1)
        pred = (csum[:, i1] - csum[:, i0]) / np.maximum(times[i1] - times[i0], SIM_STEP_S)[None, :, None]
    return np.sqrt(np.mean((pred - meas[None]) ** 2, axis=1))


def fit(cmd_t, cmd, meas_t, meas, base: BaseConfig, delays=DEFAULT_DELAYS_S, taus=DEFAULT_TAUS_S,
        meas_window_s: np.ndarray | None = None) -> dict:  # fmt: skip
    """Best (delay, tau) by the sum of v's and w's rms residuals, each relative to its best over the
    grid, under `base`'s acceleration limits (its own delay and lag are not used). meas (M, 2) at
    meas_t; meas_window_s (M,): each measurement is the mean over that long before its stamp (the truth's motion over a tick), else the value at its stamp (odometry)."""
    cmd_t, cmd, meas_t, meas = (np.asarray(x, float) for x in (cmd_t, cmd, meas_t, meas))
    sel = (meas_t > cmd_t[0] + 1.0) & (meas_t <= cmd_t[-1])  # after a second of commands: settled
    if sel.sum() < 20:
        raise ValueError(f"too few measurements while commands ran ({int(sel.sum())}): nothing to fit")
    grid = [(float(d), float(t)) for d in delays for t in taus]
    err = np.concatenate(
        [_residuals(cmd_t, cmd, meas_t[sel], meas[sel], None if meas_window_s is None else
                    np.asarray(meas_window_s, float)[sel], grid[i : i + GRID_CHUNK], base)
         for i in range(0, len(grid), GRID_CHUNK)]
    )  # fmt: skip  # (G, 2), in chunks of the grid: memory grows with the recording's length only
    score = err[:, 0] / max(err[:, 0].min(), 1e-12) + err[:, 1] / max(err[:, 1].min(), 1e-12)
    order = np.argsort(score)
    bare = grid.index((0.0, 0.0)) if (0.0, 0.0) in grid else None
    best = int(order[0])
    return {
        "cmd_delay_s": grid[best][0],
        "response_tau_s": grid[best][1],
        "v_residual_rms_mps": float(err[best, 0]),
        "w_residual_rms_radps": float(err[best, 1]),
        "bare_v_residual_rms_mps": float(err[bare, 0]) if bare is not None else math.nan,
        "bare_w_residual_rms_radps": float(err[bare, 1]) if bare is not None else math.nan,
        "measurements_count": int(sel.sum()),
        "top": [
            {
                "cmd_delay_ms": 1e3 * grid[i][0],
                "response_tau_ms": 1e3 * grid[i][1],
                "v_residual_rms_mps": float(err[i, 0]),
                "w_residual_rms_radps": float(err[i, 1]),
            }
            for i in order[:5]
        ],  # fmt: skip
    }


def _stamp_s(msg) -> float:
    return msg.header.source_stamp_ns * 1e-9


def from_recording(path: Path, source: str = "auto", base: BaseConfig | None = None) -> dict:
    """`from_run` on a recording."""
    from hilo.evaluation.walk_summary import WalkRun

    return from_run(WalkRun.from_mcap(path), source, base, name=str(path))


def from_run(run, source: str = "auto", base: BaseConfig | None = None, name: str = "the run") -> dict:
    """Commands and the measured motion of a `WalkRun`, fitted (`fit`); source: truth | odom | auto.
    base: the limits (default: the simulated walker's drive)."""
    from hilo.evaluation.walk_summary import walk_ticks

    truth = walk_ticks(run.truth)  # the walk itself: no motion to fit before or after it
    if len(run.cmd) < 20:
        raise ValueError(
            f"{name}: {len(run.cmd)} velocity commands; a recording of the robot following is needed"
        )
    if source == "auto":
        source = "truth" if len(truth) > 20 else "odom"
    if base is None:
        from hilo.planner.eval_following import deployed_base_config

        base = deployed_base_config(live_response=False)
    cmd = np.array([(_stamp_s(c), c.v, c.w) for c in run.cmd])  # WalkRun sorts each list by source stamp
    if source == "truth":
        if len(truth) < 20:
            raise ValueError(f"{name}: no simulator ground truth (hilo/<robot>/truth/world) to fit against")
        tr = np.array([(_stamp_s(t), t.robot.x, t.robot.y, t.robot.theta) for t in truth])
        dt = np.diff(tr[:, 0])
        v = np.hypot(*np.diff(tr[:, 1:3], axis=0).T) / dt
        w = np.diff(np.unwrap(tr[:, 3])) / dt
        res = fit(cmd[:, 0], cmd[:, 1:], tr[1:, 0], np.stack([v, w], 1), base, meas_window_s=dt)
    elif source == "odom":
        if len(run.odom) < 20:
            raise ValueError(f"{name}: no odometry (hilo/<robot>/odom) to fit against")
        od = np.array([(_stamp_s(o), o.v, o.w) for o in run.odom])
        if len(truth) > 20:  # the walk's span, as for the truth (none recorded, or too short: all of it)
            od = od[(od[:, 0] >= _stamp_s(truth[0])) & (od[:, 0] <= _stamp_s(truth[-1]))]
            if len(od) < 20:
                raise ValueError(f"{name}: {len(od)} odometry samples during the walk; too few to fit")
        res = fit(cmd[:, 0], cmd[:, 1:], od[:, 0], od[:, 1:], base)
    else:
        raise ValueError(f"source must be truth, odom or auto, got {source!r}")
    res["source"] = source
    res["commands_count"] = len(cmd)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo eval base-response", description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path, help="an MCAP with hilo/<robot>/cmd and the truth or odometry")
    ap.add_argument("--source", default="auto", choices=("auto", "truth", "odom"),
                    help="what the motion is measured by (auto: the truth if recorded, else odometry)")  # fmt: skip
    ap.add_argument("--drive-config", type=Path, default=None,
                    help="the drive whose [wheels.limits] the setpoint moves under (default: the simulated walker's, "
                    "deploy/sim/drive.toml)")  # fmt: skip
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from hilo.planner.eval_following import DEPLOYED_DRIVE, deployed_base_config

    drive = args.drive_config or DEPLOYED_DRIVE
    try:
        if not drive.is_file():
            raise ValueError(f"--drive-config {drive}: no such file")
        base = deployed_base_config(path=drive, live_response=False)
        res = from_recording(args.recording, args.source, base)
    except (ValueError, OSError) as e:
        print(f"hilo eval base-response: {e}", file=sys.stderr)  # stdout holds the table and the JSON
        return 2
    metrics = {k: v for k, v in res.items() if k not in ("top", "source")}
    text = "\n".join(
        [
            f"{args.recording}: {res['commands_count']} commands, {res['measurements_count']} measurements "
            f"({res['source']}), the setpoint under the limits of {drive}: accel {base.a_max_mps2:g} m/s^2, "
            f"braking {base.d_max_mps2 or base.a_max_mps2:g} m/s^2, yaw {base.alpha_max_radps2:g} rad/s^2",
            f"best fit: each command {1e3 * res['cmd_delay_s']:.0f} ms after its scan, the velocity through a "
            f"{1e3 * res['response_tau_s']:.0f} ms lag; rms residual v {res['v_residual_rms_mps']:.4f} m/s, "
            f"w {res['w_residual_rms_radps']:.4f} rad/s (at once, 0 and 0: {res['bare_v_residual_rms_mps']:.4f} "
            f"and {res['bare_w_residual_rms_radps']:.4f})",
            "",
            format_table(res["top"]),
        ]
    )
    emit(metrics, run_info({"recording": str(args.recording), "source": res["source"], "drive_config": str(drive)},
                           files=[str(args.recording)]),
         as_json=args.json, text=text)  # fmt: skip
    return 0
