"""The leg tracker on simulated rollator scans of the real walking trials (`hilo eval tracking --walking`).

Each trial (a C3D of `walking/c3d/` or a pelvis CSV of `walking/pelvis_csv/`) becomes a simulated user:
a C3D whose legs carry markers gives its own legs (`user_from_leg_trial`), every other trial its
pelvis path with legs from the fitted gait model (`user_from_trajectory`). The laser rides on the
reference rollator (`WalkerWorld(base="reference")`, where a pushed rollator would be), facing the
user; the tracker runs on its scans with the rollator's odometry (the change of the laser pose
between scans: a real rollator has wheel encoders; here the odometry is exact).

Scoring, per trial:
- CoM: the tracker's estimate (laser frame) is put into the world with the known laser pose of the
  truth and compared with the mocap pelvis on every scan where the tracker reports the user
  (`com_rmse_m`; the first `skip_s` of each trial excluded: the filter's velocity starts at zero).
  `found_frac` is the share of scans after the first acquisition where the user is reported;
  `acquire_s` how long the first acquisition took.
- What the laser cannot see: `legs_pelvis_along_m` is the trial's mean offset, along the walking
  direction, of the midpoint of its two legs at the laser's height from its pelvis (from the mocap).
  It is each subject's own anatomy and gait (a crouch gait's shins run far ahead of its pelvis), and
  the tracker, which sees only the legs, carries it as a bias. `com_rmse_given_offset_m` scores the
  estimate against the pelvis moved by that trial's mean offset (along and across): the CoM RMSE a
  tracker calibrated to this user would reach, i.e. the error of the tracking itself.
- Strides: each tracker heel strike with a stride estimate is matched to the nearest mocap heel
  strike (within `match_s`) that closes a mocap stride (distance between successive heel strikes of
  the same foot); `stride_error_m` is the mean absolute error over the matched ones. The first
  `skip_strides` tracker strides of a trial are left out (the tracker's first stride needs two steps
  it has seen from their start). `stride_detected_frac`: mocap strides that got a tracker stride.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hilo.algorithms.legtracking import PersonTracker, ScanGeometry, TrackerConfig
from hilo.algorithms.walker_world.user import UserMotion, user_from_leg_trial, user_from_trajectory
from hilo.algorithms.walker_world.world import WalkerWorld, WorldConfig

log = logging.getLogger(__name__)

OWN = "own_markers"
MODEL = "gait_model"


@dataclass
class WalkingEvalConfig:
    # Leave the first 0.3 s out of the CoM score: ~10 scans for the acquisition (2 scans) and for
    # the filter's velocity, which starts at zero, to settle.
    skip_s: float = 0.3
    # A tracker strike is matched to a mocap strike within a quarter of a typical stride period
    # (~1.1 s): the shin separation peaks within ~0.1 s of the heel strike.
    match_s: float = 0.25
    # Tracker strides left out at the start of each trial (none: the first stride is scored too; its
    # first step may start mid-swing at the acquisition, so that stride can come out short).
    skip_strides: int = 0
    # Trial folders (first path component under DIR's c3d/ or the CSV's sample prefix) used to tune
    # the tracker's rollator preset; the report split is the rest. Three labs/subjects of the 10:
    # normal (sample_00), slow (sample_10) and very slow (sample_25) walking.
    tune_groups: tuple[str, ...] = ("sample_00", "sample_10", "sample_25")
    odometry: bool = True  # give the tracker the rollator's (exact) odometry
    world_seed: int = 0


@dataclass
class TrialSource:
    name: str  # e.g. "sample_32/vicon_zerowire"
    group: str  # e.g. "sample_32"
    path: Path
    kind: str  # "c3d" or "csv"


@dataclass
class TrialRun:
    """What the tracker did on one simulated trial (world frame unless said)."""

    name: str
    group: str
    legs_from: str  # OWN or MODEL
    t: np.ndarray
    com_true: np.ndarray  # (N, 2) mocap pelvis
    com_est: np.ndarray  # (N, 2) tracker estimate, put into the world; NaN where not reported
    com_v_est: np.ndarray  # (N, 2) its velocity estimate, in the world frame; NaN where not reported
    found: np.ndarray  # (N,) bool
    laser_pose: np.ndarray  # (N, 3) x, y, theta of the laser in the world
    heading: np.ndarray  # (N,) the user's walking direction (truth)
    legs_mid_true: np.ndarray  # (N, 2) midpoint of the user's two legs at the laser's height (truth)
    strides_est: list[tuple[float, float]]  # (strike time, stride length) from the tracker
    strides_true: list[tuple[float, float]]  # (strike time, stride length) from the mocap
    meta: dict = field(default_factory=dict)


def _group_of(name: str) -> str:
    return name.split("/")[0].split("__")[0]


def discover(root: Path | str) -> list[TrialSource]:
    """Every walking trial under `root`: C3D files (any depth) and pelvis CSVs (any depth). A CSV
    is named as its source C3D (`sample_32__vicon_zerowire.csv` -> `sample_32/vicon_zerowire`)."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root} is not a folder")
    out = []
    for p in sorted(root.rglob("*.c3d")):
        rel = p.relative_to(root).with_suffix("")
        parts = rel.parts
        if parts and parts[0] == "c3d":  # DIR = walking/: names as under walking/c3d/
            parts = parts[1:]
        name = "/".join(parts) if parts else p.stem
        out.append(TrialSource(name=name, group=_group_of(name), path=p, kind="c3d"))
    for p in sorted(root.rglob("*.csv")):
        with p.open() as f:
            head = f.readline()
        if not head.startswith("#"):
            continue  # not a pelvis CSV
        name = p.stem.replace("__", "/")
        out.append(TrialSource(name=name, group=_group_of(name), path=p, kind="csv"))
    return out


def load_user(src: TrialSource, legs: str = "auto") -> UserMotion:
    """The simulated user of a trial. legs="auto": a C3D with leg markers gives its own legs, all
    else the gait model; legs="model": the gait model for every trial."""
    if src.kind == "c3d":
        from hilo.data import c3d
        from hilo.data.walking import resample_to_laser

        trial = c3d.load_trial(src.path)
        if legs == "auto" and trial.has_legs:
            u = user_from_leg_trial(c3d.resample_legs(trial))
        else:
            from hilo.data.trajectory import Trajectory

            ok = np.isfinite(trial.pelvis[:, 0])
            traj = Trajectory(t=trial.t[ok], xy=trial.pelvis[ok], source=str(src.path), meta={})
            u = user_from_trajectory(resample_to_laser(traj))
    else:
        from hilo.data.walking import load_pelvis

        u = user_from_trajectory(load_pelvis(src.path, resampled=True))
    u.source = src.name
    return u


def geometry_of_laser(world: WalkerWorld) -> ScanGeometry:
    g = world.laser.cfg.geometry()
    return ScanGeometry(g["angle_min"], g["angle_increment"], g["n_beams"], g["range_min"], g["range_max"])


def _odom(prev: np.ndarray, cur: np.ndarray) -> tuple[float, float, float]:
    """The laser's new pose in its previous frame."""
    c, s = math.cos(prev[2]), math.sin(prev[2])
    d = cur[:2] - prev[:2]
    return (c * d[0] + s * d[1], -s * d[0] + c * d[1], math.remainder(cur[2] - prev[2], 2 * math.pi))


def run_trial(
    user: UserMotion,
    tracker_cfg: TrackerConfig | None = None,
    cfg: WalkingEvalConfig | None = None,
    world_cfg: WorldConfig | None = None,
    name: str | None = None,
) -> TrialRun:
    """Simulate the rollator's scans of `user` and run the tracker on them."""
    cfg = cfg or WalkingEvalConfig()
    wcfg = world_cfg or WorldConfig(seed=cfg.world_seed)
    world = WalkerWorld(user, base="reference", cfg=wcfg)
    tracker = PersonTracker(geometry_of_laser(world), tracker_cfg or TrackerConfig.rollator())
    n = world.n_ticks
    est = np.full((n, 2), np.nan)
    est_v = np.full((n, 2), np.nan)
    found = np.zeros(n, dtype=bool)
    poses = np.zeros((n, 3))
    strides: list[tuple[float, float]] = []
    prev = None
    for k in range(n):
        tick = world.step()
        lp = np.array(world.laser.pose_in_world(tick.truth.robot_pose))
        poses[k] = lp
        od = _odom(prev, lp) if (cfg.odometry and prev is not None) else None
        prev = lp
        e = tracker.update(tick.scan.ranges, tick.scan.stamp_s, od)
        found[k] = e.found
        if e.found:
            c, s = math.cos(lp[2]), math.sin(lp[2])
            est[k] = (lp[0] + c * e.x - s * e.y, lp[1] + s * e.x + c * e.y)
            est_v[k] = (c * e.vx - s * e.vy, s * e.vx + c * e.vy)  # world velocity (odometry given)
        if e.heel_strikes and math.isfinite(e.stride_length_m):
            strides.append((float(e.heel_strikes[-1].stamp_s), float(e.stride_length_m)))
    truth = [(h.t, float(h.stride_length_m)) for h in user.heel_strikes if h.stride_length_m is not None]
    nm = name or user.source
    return TrialRun(
        name=nm,
        group=_group_of(nm),
        legs_from=OWN if user.legs_from == "markers" else MODEL,
        t=user.t.copy(),
        com_true=user.com.copy(),
        com_est=est,
        com_v_est=est_v,
        found=found,
        laser_pose=poses,
        heading=user.heading.copy(),
        legs_mid_true=user.legs.mean(axis=1),
        strides_est=strides,
        strides_true=truth,
    )


def tracker_states(
    user: UserMotion, world_seed: int = 0, tracker_cfg: TrackerConfig | None = None
) -> np.ndarray:
    """(N, 4) [x, y, vx, vy]: the tracker's CoM state, in the world frame, on the simulated scans of
    `user` from the reference rollator (exact odometry); NaN where it reported no user."""
    cfg = WalkingEvalConfig(world_seed=world_seed)
    run = run_trial(user, tracker_cfg, cfg, WorldConfig(seed=world_seed))
    return np.concatenate([run.com_est, run.com_v_est], axis=1)


def match_strides(
    est: list[tuple[float, float]], true: list[tuple[float, float]], match_s: float, skip: int = 0
) -> list[tuple[float, float, float]]:
    """(time, estimated, true) for each tracker stride (after the first `skip`) matched one-to-one
    to the nearest mocap stride-closing heel strike within match_s."""
    if not true:
        return []
    tt = np.array([x[0] for x in true])
    used = set()
    out = []
    for t, s in est[skip:]:
        d = np.abs(tt - t)
        j = int(np.argmin(d))
        if d[j] <= match_s and j not in used:
            used.add(j)
            out.append((t, s, true[j][1]))
    return out


def score_run(run: TrialRun, cfg: WalkingEvalConfig | None = None) -> dict:
    cfg = cfg or WalkingEvalConfig()
    n = len(run.t)
    first = int(np.argmax(run.found)) if run.found.any() else n
    after = np.arange(n) >= first
    use = run.found & (run.t >= run.t[0] + cfg.skip_s)
    d = run.com_est - run.com_true
    err = np.hypot(d[:, 0], d[:, 1])
    h = np.stack([np.cos(run.heading), np.sin(run.heading)], axis=1)  # walking direction
    n_left = np.stack([-h[:, 1], h[:, 0]], axis=1)  # and its left
    along, lat = np.sum(d * h, axis=1), np.sum(d * n_left, axis=1)
    # The legs' mean offset from the pelvis in the walking frame, and the error once it is known.
    o = run.legs_mid_true - run.com_true
    o_along = float(np.mean(np.sum(o * h, axis=1)[use])) if use.any() else math.nan
    o_lat = float(np.mean(np.sum(o * n_left, axis=1)[use])) if use.any() else math.nan
    d_cal = d - (o_along * h + o_lat * n_left)
    err_cal = np.hypot(d_cal[:, 0], d_cal[:, 1])
    m = match_strides(run.strides_est, run.strides_true, cfg.match_s, cfg.skip_strides)
    se = np.array([a - b for _, a, b in m])
    return {
        "com_rmse_m": float(np.sqrt(np.mean(err[use] ** 2))) if use.any() else math.nan,
        "com_max_m": float(np.max(err[use])) if use.any() else math.nan,
        "com_bias_along_m": float(np.mean(along[use])) if use.any() else math.nan,
        "com_bias_lateral_m": float(np.mean(lat[use])) if use.any() else math.nan,
        "legs_pelvis_along_m": o_along,
        "com_rmse_given_offset_m": float(np.sqrt(np.mean(err_cal[use] ** 2))) if use.any() else math.nan,
        "found_frac": float(run.found[after].mean()) if after.any() else 0.0,
        "acquire_s": float(run.t[first] - run.t[0]) if first < n else math.nan,
        "stride_error_m": float(np.mean(np.abs(se))) if se.size else math.nan,
        "stride_bias_m": float(np.mean(se)) if se.size else math.nan,
        "stride_max_error_m": float(np.max(np.abs(se))) if se.size else math.nan,
        "strides_matched_count": int(se.size),
        "strides_true_count": len(run.strides_true),
        "stride_detected_frac": se.size / len(run.strides_true) if run.strides_true else math.nan,
        "scans_count": n,
        "_sq_err_sum": float(np.sum(err[use] ** 2)),
        "_sq_err_cal_sum": float(np.sum(err_cal[use] ** 2)),
        "_n_com": int(use.sum()),
        "_stride_errors": se.tolist(),
    }


def pool(scores: list[dict]) -> dict:
    """Overall figures of a set of trials: CoM RMSE over all their scored scans, stride error over
    all their matched strides, the worst trial, counts."""
    if not scores:
        return {"trials_count": 0}
    n = sum(s["_n_com"] for s in scores)
    se = np.array([e for s in scores for e in s["_stride_errors"]])
    nt = sum(s["strides_true_count"] for s in scores)
    rm = [s["com_rmse_m"] for s in scores if math.isfinite(s["com_rmse_m"])]
    st = [s["stride_error_m"] for s in scores if math.isfinite(s["stride_error_m"])]
    return {
        "com_rmse_m": math.sqrt(sum(s["_sq_err_sum"] for s in scores) / n) if n else math.nan,
        "com_rmse_worst_trial_m": max(rm) if rm else math.nan,
        "com_rmse_given_offset_m": math.sqrt(sum(s["_sq_err_cal_sum"] for s in scores) / n)
        if n
        else math.nan,
        "stride_error_m": float(np.mean(np.abs(se))) if se.size else math.nan,
        "stride_bias_m": float(np.mean(se)) if se.size else math.nan,
        "stride_error_worst_trial_m": max(st) if st else math.nan,
        "found_frac": float(np.mean([s["found_frac"] for s in scores])),
        "acquire_max_s": max(s["acquire_s"] for s in scores),
        "strides_matched_count": int(se.size),
        "stride_detected_frac": se.size / nt if nt else math.nan,
        "trials_count": len(scores),
    }


def public(score: dict) -> dict:
    return {k: v for k, v in score.items() if not k.startswith("_")}
