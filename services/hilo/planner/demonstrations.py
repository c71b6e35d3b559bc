"""Demonstrations for the follow policy, and the ground truth the following evaluation scores against.

Sources (`walk_sources`), split by trial / track, never by window:
- the 20 walking mocap trials (`walking/pelvis_csv/`): `WALKING_HOLDOUT` (5 trials, one per lab
  where a lab has several, the two longest included) are held out for evaluation, and with them the
  other 5 walks of their subjects (`hilo.data.splits.POLICY_HELD_OUT`, "held_out"): the other 10 train;
- ETH/UCY tracks of `raw/all_data` usable as a walk: at least `min_duration_s` (8 s) and
  `min_path_m` (5 m) long, mean speed within `speed_range_mps` (0.5-1.8 m/s, walking, not
  standing or running); `biwi_eth.txt` is left out because its step is really ~0.667 s, not the
  0.4 s the files assume, so its speeds are wrong. A track is held out when the sha256 of
  `file:ped_id:first_frame` falls in the first `ethucy_test_frac` (20 %) of the hash range. The
  intention models (HuMIM, coupling) train on `raw/train/`, the first 80 % of each file's frames,
  so most of those tracks' pedestrians are in their training data: `ethucy_sources(...,
  unseen_by_intention=True)`, which `hilo eval following` uses for its held-out split, keeps only the
  held-out tracks whose pedestrian `raw/train/` does not hold.

For each source and gait profile (`walker_world.profiles`): the user (`user_from_trajectory`: CoM
path, legs and heel strikes from the fitted gait model), the reference rollator
(`walker_world.reference`, its constants as fixed there) and its ground-truth (v, w).

A demonstration window at tick t: input = the human states x^H_{t+1..t+T} (T = 10, the states a
forecast at t covers) as the robot will see them, in the reference rollator's frame at t; target =
the reference rollator's (v, w) at t..t+T-1 (the policy is sequence to sequence). Training windows
also come as corrective copies (`DemoConfig.corrective_copies`, one for the committed policy), seen
from a pose off the reference and labelled with how a unicycle there returns to the reference's
path (`DemoConfig.corrective_label`); held-out windows never. What the robot
sees (`DemoConfig.input`, named in every artefact as `input_source`):

- "forecast": what the planner is really given. The rollator's laser on the reference
  path scans the user's legs, the leg tracker's rollator preset estimates the CoM state from the
  scans (`hilo.sensing.tracking_walking.tracker_states`), and the committed HuMIM forecasts
  x^H_{t+1..t+T} from the tracker's last `history` states, as `hilo intention` does. Ticks without a
  full tracked history give no window.
- "standin" (the default, which trains the committed policy: see `DemoConfig.input`): the
  ground-truth future states plus the stand-in tracker's noise (`hilo.planner.standins`).
"""

from __future__ import annotations

import functools
import hashlib
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hilo.algorithms.planner import PlannerConfig, to_robot_frame
from hilo.algorithms.walker_world.geometry import wrap
from hilo.algorithms.walker_world.profiles import PROFILES, ProfileConfig
from hilo.algorithms.walker_world.reference import ReferenceConfig, ReferencePath, reference_for_user
from hilo.algorithms.walker_world.user import UserMotion, user_from_trajectory
from hilo.data import ethucy, splits, walking
from hilo.data.trajectory import Trajectory
from hilo.planner.standins import EstimateNoise, noisy_states

log = logging.getLogger(__name__)

#: Held-out walking trials: one of each multi-trial lab, plus single-trial labs with long walks.
WALKING_HOLDOUT = splits.FOLLOWING_TEST  # the project's split: intention models never see them either
ETHUCY_FILES = (
    "biwi_hotel.txt",
    "crowds_zara01.txt",
    "crowds_zara02.txt",
    "crowds_zara03.txt",
    "students001.txt",
    "students003.txt",
    "uni_examples.txt",
)
INPUT_SOURCES = {
    "forecast": "HuMIM forecasts from the leg tracker's output on simulated scans (as hilo intention)",
    "standin": "ground-truth CoM states + stand-in tracker noise",
}


@dataclass
class DemoConfig:
    horizon: int = 10  # T, the paper's
    min_duration_s: float = 8.0  # long enough for several strides and a turn
    min_path_m: float = 5.0
    speed_range_mps: tuple[float, float] = (0.5, 1.8)  # walking, not standing around or running
    ethucy_test_frac: float = 0.2  # the usual 80/20 split, by track
    #: ETH/UCY training tracks used, at most (random, seeded): keeps a build within ~1 min here.
    max_ethucy_train: int = 300
    #: Each ETH/UCY track gets one profile (cycled in this order); walking trials get all four.
    profiles: tuple[str, ...] = PROFILES
    window_stride: int = 2  # consecutive windows overlap in 9 of 10 states: every 2nd is plenty
    #: What the policy is given (see the module docstring). "standin" trains the committed policy:
    #: trained on "forecast" demonstrations (same recipe, 30 epochs, test L1 0.109 on its own held-out
    #: windows) the policy followed worse in the closed loop on the held-out walking trials with the
    #: real perception (position RMSE 0.235 vs 0.213 m for policy_mpc, 1.10 vs 0.28 m for imitation,
    #: `hilo eval following --walking ... --profile all`, 2026-12-13): what the robot sees in closed
    #: loop differs from the reference rollator's open-loop view, and the noisier stand-in makes the
    #: policy the more robust to it.
    input: str = "standin"
    #: Corrective demonstrations (in the spirit of DART, Laskey et al. 2017): per window, this many
    #: extra copies seen from a robot pose off the reference, along its heading by N(0, along std)
    #: and turned by N(0, heading std), labelled with how the reference rollator itself returns from
    #: there: its own first-order lag (`reference.tau_s`), v = v_ref cos(dtheta) - d_along / tau,
    #: w = w_ref - dtheta / tau, the offsets decaying with that lag over the window. The reference's
    #: own windows never leave its path, so a policy trained on them alone has never seen a robot
    #: that lags its user and keeps the user's pace instead of closing the gap. Measured with these
    #: "lag" labels against the swaying reference (the policy then trained without copies, 30 epochs;
    #: one copy at along 0.3 m and heading 0.05 rad; Table II's held-out runs, 3 seeds): imitation no longer drifts off on
    #: long walks (ETH/UCY position RMSE 0.950 -> 0.527 m, separation 0.754 -> 0.400 m), but policy_mpc
    #: did not gain: walking 0.305/0.210/0.573/0.194 -> 0.312/0.234/0.577/0.202 (position, v, w,
    #: separation), ETH/UCY 0.329/0.200/0.350/0.246 -> 0.324/0.228/0.358/0.236 (baseline: the same
    #: machine, the planner then without its heading corridor, results/table2_*_no_heading_limit.txt).
    #: The labels' return at the reference's 0.3 s lag asks for up to ~1 m/s of correction, and v got
    #: worse on both sets (results/table2_*_corrective_demos.txt; `hilo train policy
    #: --corrective-copies 1`).
    #: The committed policy (since 2026-12-21) trains with one "tracking" copy per window: see
    #: corrective_label.
    corrective_copies: int = 1
    corrective_along_std_m: float = 0.2
    corrective_heading_std_rad: float = 0.25
    #: Sideways offset of the corrective copies' pose ("tracking" labels only).
    corrective_lateral_std_m: float = 0.3
    #: How a corrective copy is labelled: "lag", the reference's own first-order return (above), or
    #: "tracking", the (v, w) of a unicycle that starts at the offset pose and tracks the reference's
    #: poses over the window under Kanayama's law (Kanayama et al. 1990): in the robot frame, with
    #: errors (e_x, e_y, e_th) to the reference pose, v = v_r cos e_th + k_x e_x,
    #: w = w_r + v_r (k_y e_y + k_th sin e_th), clipped to the planner's bounds. A unicycle cannot
    #: step sideways: only such a law says how a sideways offset is undone (turn towards the path, then
    #: back), which the lag's formula cannot. Measured 2026-12-21 (AMD EPYC) against the sway-free
    #: reference (ReferenceConfig.walk_cutoff_hz 0.3, the coupling model retrained on it), on the
    #: `--tune-mpc` subset's training walks and tracks, seed 0, the deployed planner; position RMSE
    #: walking / ETH/UCY, policy_mpc then imitation:
    #: - the policy trained before (no copies, against the swaying reference): 0.127 / 0.280,
    #:   imitation 0.200 / 0.387 (policy_mpc's w 0.251 / 0.274 rad/s);
    #: - retrained on the sway-free reference without copies: ETH/UCY 0.91, imitation 1.32 (it hardly
    #:   turned: see ReferenceConfig.walk_cutoff_hz);
    #: - one "tracking" copy, along 0.1 m, lateral 0.15 m, heading 0.15 rad (test L1 0.086): 0.140 /
    #:   0.326, imitation 0.158 / 0.723 (w 0.203 / 0.247);
    #: - along 0.2, lateral 0.3, heading 0.25 (the committed policy, test L1 0.086): 0.130 / 0.247,
    #:   imitation 0.146 / 0.297 (w 0.251 / 0.286);
    #: - along 0.3, lateral 0.5, heading 0.4 (test L1 0.086): 0.126 / 0.259, imitation 0.150 / 0.282
    #:   (w 0.253 / 0.301).
    #: Held out (Table II, 3 seeds, the bare base): services/hilo/planner/results/table2_*_bare_base.txt.
    corrective_label: str = "tracking"
    #: (k_x 1/s, k_y 1/m^2, k_th 1/m): k_x the kinematic baseline's separation gain; k_y and k_th put
    #: the lateral error's response at natural frequency 2 v_r rad/s, critically damped.
    #: In the closed loop the policy weaves near that frequency (measured 2026-12-24, a training track,
    #: biwi_hotel ped 24, normal: the reference's w 0.095 rad/s rms, the command's 0.51 for policy_mpc
    #: and 0.52 for imitation, swinging +-1 rad/s with a ~3 s period, against 0.135 for the kinematic
    #: law), which is most of the w column policy_mpc loses. Softer gains (`hilo train policy
    #: --corrective-gains`, 900 s, AMD EPYC) take the weave out and leave the ~1 Hz sway, which
    #: PlannerConfig.sway_filter_tau_s then lowers; but the slower return costs position and
    #: separation, and imitation, the same policy, gains in w too. `--tune-mpc` subset (seed 0),
    #: objective against this default's 1.033 (policy_mpc's pooled w walking / ETH/UCY 0.241 / 0.302,
    #: position 0.131 / 0.260): (1.5, 1, 2) 0.975 (w 0.181 / 0.206, position 0.171 / 0.441),
    #: (1.5, 0.25, 1) 1.125, (1.5, 2, 2.83) 0.982, (3, 1, 2) 0.938; with the sway filter (0.3 s):
    #: (1.5, 1, 2) 0.951, (3, 1, 2) 0.888 (w 0.144 / 0.184, position 0.184 / 0.455), (3, 2, 2.83)
    #: 0.888 (0.165 / 0.231, 0.153 / 0.380), (3, 2, 4) 0.944. Held out (Table II, 3 seeds), per-profile
    #: cells lost walking + ETH/UCY, against 8 + 4 for this default: (1.5, 1, 2) 10 + 7, with the sway
    #: filter 9 + (not run); (3, 1, 2) with it 9 + 3 (pooled policy_mpc w 0.205 / 0.159 against 0.306 /
    #: 0.316, position 0.302 / 0.389 against 0.263 / 0.272, separation 0.202 / 0.290 against 0.173 /
    #: 0.218); (3, 2, 2.83) with it 7 + 6 (w 0.231 / 0.202, position 0.285 / 0.354); results/table2_*_
    #: corrective_gains_*_sway_filter.txt. With (3, 1, 2), the filter and less exploration in w
    #: (explore_w_std = explore_w_offset_std = 0.05): 7 + 1 cells lost held out (w 0.183 / 0.144, the
    #: pooled w won on both sets; position 0.311 / 0.438, separation 0.197 / 0.312) and 8 + 1 on the
    #: training split (`--split train`, walking 1 seed, ETH/UCY 3 tracks x 3 seeds) against this
    #: default's 8 + 6, so not a choice made on the held-out walks alone; but `make demo` with it
    #: followed at position RMSE 0.627 m (separation 0.363) against 0.284 (0.179): it turned late
    #: and swung up to 1.5 m wide of the user's turns. A follower that loses its user's turns is worse
    #: for that user than one that weaves, whatever the table counts: not deployed. The demo walk
    #: stepped (`closed_loop` on recordings/ethucy_walk.csv, the live base's response, seeds 0 / 1)
    #: shows the same in a minute: position 0.703 / 0.596 m against this default's 0.305 / 0.284, the
    #: robot farther from its user than the reference (separation bias +0.142 m against +0.023, wide
    #: in the turns); more turn authority for the MPC (explore_w_offset_std 0.3, and cost_terminal 20)
    #: brings it to 0.432 and 0.399 (seed 0).
    corrective_gains: tuple[float, float, float] = (1.5, 4.0, 4.0)
    noise: EstimateNoise = field(default_factory=EstimateNoise)  # input="standin" only
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    seed: int = 0


@dataclass
class WalkSource:
    name: str
    kind: str  # "walking" or "ethucy"
    split: str  # "train" or "test"
    #: The trajectory, or a function that makes it on first use: an ETH/UCY track is smoothed and
    #: resampled only if it is walked (a tuning subset uses a few of the ~860; all of them take ~6 s).
    trajectory: Trajectory | Callable[[], Trajectory]
    file: Path

    @property
    def traj(self) -> Trajectory:
        if callable(self.trajectory):
            self.trajectory = self.trajectory()
        return self.trajectory


@dataclass
class Demo:
    """One source under one profile: the user, the reference rollator and the robot's view."""

    source: WalkSource
    profile: str
    user: UserMotion
    ref: ReferencePath
    estimates: np.ndarray  # (N, 4) the CoM states the robot estimates (NaN where the tracker lost the user)
    views: np.ndarray  # (N, T, 4) x^H_{t+1..t+T} as the robot sees them at each t, world frame; NaN: none


def ethucy_held_out(track: ethucy.Track, frac: float) -> bool:
    key = f"{track.file}:{track.ped_id}:{int(track.frames[0])}".encode()
    return int(hashlib.sha256(key).hexdigest()[:8], 16) / 16**8 < frac


def usable_track(track: ethucy.Track, cfg: DemoConfig) -> bool:
    if track.duration_s < cfg.min_duration_s or track.path_length_m < cfg.min_path_m:
        return False
    lo, hi = cfg.speed_range_mps
    return lo <= track.path_length_m / track.duration_s <= hi


def walking_sources(split: str | None = None, directory: Path | None = None) -> list[WalkSource]:
    files = sorted(Path(directory).glob("*.csv")) if directory else walking.pelvis_files()
    out = []
    for f in files:
        name = walking.trial_name(f)
        # the test walks' subjects' other walks are neither: a policy that trained on one walk of a
        # subject is not being tested on a new person's walk (hilo.data.splits)
        s = "test" if name in WALKING_HOLDOUT else "held_out" if name in splits.POLICY_HELD_OUT else "train"
        if split in (None, s):
            out.append(WalkSource(name, "walking", s, walking.load_pelvis(f, resampled=True), Path(f)))
    return out


@functools.cache
def intention_train_peds(all_data_file: Path) -> frozenset[int] | None:
    """The pedestrian ids of one `raw/all_data` file that the intention models trained on: those of
    `raw/train/<name>_train.txt` beside it (None: no such file, nothing to check against)."""
    f = Path(all_data_file).parent.parent / "train" / f"{Path(all_data_file).stem}_train.txt"
    if not f.exists():
        return None
    return frozenset(int(tr.ped_id) for tr in ethucy.load_file(f, min_steps=1))


def ethucy_sources(
    split: str | None = None,
    cfg: DemoConfig | None = None,
    directory: Path | None = None,
    unseen_by_intention: bool = False,
) -> list[WalkSource]:
    """Usable tracks of the split. `unseen_by_intention`: held-out tracks only where the intention models
    never saw their pedestrian (see the module docstring); training tracks are unaffected."""
    cfg = cfg or DemoConfig()
    out = []
    for fname in ETHUCY_FILES:
        path = Path(directory) / fname if directory else ethucy.raw_file(fname)
        if not path.exists():
            continue
        seen = intention_train_peds(path) if unseen_by_intention else None
        if unseen_by_intention and seen is None:
            log.warning("%s: no raw/train file beside it, held-out tracks not checked against the "
                        "intention models' training data", path)  # fmt: skip
        for tr in ethucy.load_file(path, min_steps=5):
            if not usable_track(tr, cfg):
                continue
            s = "test" if ethucy_held_out(tr, cfg.ethucy_test_frac) else "train"
            if s == "test" and seen is not None and int(tr.ped_id) in seen:
                continue
            if split in (None, s):
                name = f"{fname.removesuffix('.txt')}:ped{tr.ped_id}:f{int(tr.frames[0])}"
                out.append(WalkSource(name, "ethucy", s, functools.partial(ethucy.to_walking, tr), path))
    return out


def make_demo(src: WalkSource, profile: str, cfg: DemoConfig, seed: int = 0) -> Demo:
    pc = ProfileConfig(name=profile, seed=seed)
    user = user_from_trajectory(src.traj, profile=pc)
    ref = reference_for_user(user, cfg.reference)
    if cfg.input == "forecast":
        from hilo.sensing.tracking_walking import tracker_states

        est = tracker_states(user, world_seed=seed)
        views = forecast_views(est, _humim())
    elif cfg.input == "standin":
        rng = np.random.default_rng(seed + 7919)
        est = noisy_states(user.com, user.com_v, float(np.median(np.diff(user.t))), cfg.noise, rng)
        idx = np.minimum(np.arange(len(est))[:, None] + 1 + np.arange(cfg.horizon)[None, :], len(est) - 1)
        views = est[idx]
        views[len(est) - cfg.horizon :] = np.nan  # no future left to see
    else:
        raise ValueError(f"demonstration input {cfg.input!r} unknown (forecast or standin)")
    return Demo(src, profile, user, ref, est, views)


_HUMIM = None


def _humim():
    """The committed HuMIM (the one `hilo intention` loads), verified, loaded once."""
    global _HUMIM
    if _HUMIM is None:
        from hilo.intention.predictor import WEIGHTS_DIR
        from hilo.models import humim as hm
        from hilo.models import weights

        _HUMIM = weights.verify(
            weights.load(WEIGHTS_DIR, "humim"), hm.build, expected_model=hm.MODEL_NAME
        ).eval()
    return _HUMIM


def humim_sha256() -> str:
    from hilo.intention.predictor import WEIGHTS_DIR
    from hilo.models import weights

    return weights.load(WEIGHTS_DIR, "humim").sha256


def forecast_views(est: np.ndarray, model) -> np.ndarray:
    """(N, T, 4): at each tick t with `history` tracked states up to t, the model's forecast of
    t+1..t+T in the world frame (the network works relative to the window's first position)."""
    import torch

    h, t_ = model.cfg.history, model.cfg.horizon
    n = len(est)
    out = np.full((n, t_, 4), np.nan)
    if n < h:
        return out
    ends = np.arange(h - 1, n)
    hist = est[ends[:, None] - h + 1 + np.arange(h)[None, :]].copy()
    ok = np.isfinite(hist).all(axis=(1, 2))
    hist, ends = hist[ok], ends[ok]
    if not len(ends):
        return out
    origin = hist[:, 0:1, 0:2].copy()
    hist[..., 0:2] -= origin
    with torch.inference_mode():
        pred = model(torch.as_tensor(hist, dtype=torch.float32)).numpy().astype(np.float64)
    pred[..., 0:2] += origin
    out[ends] = pred
    return out


def windows(
    demo: Demo, horizon: int, stride: int = 1, cfg: DemoConfig | None = None, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(X (M, T, 4) human states t+1..t+T in the reference frame at t, Y (M, T, 2) reference (v, w)
    at t..t+T-1), followed by `cfg.corrective_copies` corrective copies of each window (see
    DemoConfig), drawn with `seed`."""
    n = len(demo.user.t)
    starts = np.arange(0, n - horizon - 1, stride)
    starts = starts[np.isfinite(demo.views[starts]).all(axis=(1, 2))]  # the robot sees a forecast
    copies = cfg.corrective_copies if cfg is not None else 0
    m = len(starts)
    X = np.empty(((1 + copies) * m, horizon, 4), np.float32)
    Y = np.empty(((1 + copies) * m, horizon, 2), np.float32)
    vw = np.stack([demo.ref.v, demo.ref.w], axis=1)
    for i, t in enumerate(starts):
        X[i] = to_robot_frame(demo.views[t], demo.ref.pose[t])
        Y[i] = vw[t : t + horizon]
    if copies:
        if cfg.corrective_label not in ("lag", "tracking"):
            raise ValueError(f"corrective label {cfg.corrective_label!r} unknown (lag or tracking)")
        if cfg.corrective_label == "lag" and cfg.corrective_lateral_std_m > 0:
            raise ValueError("a sideways offset needs corrective_label 'tracking': the lag cannot undo it")
        rng = np.random.default_rng(seed)
        dt = float(np.median(np.diff(demo.user.t)))
        tau = cfg.reference.tau_s
        decay = np.exp(-np.arange(horizon) * dt / tau)  # the offsets over the window, the lag's own
        for c in range(copies):
            along = rng.normal(0.0, cfg.corrective_along_std_m, m)
            dth = rng.normal(0.0, cfg.corrective_heading_std_rad, m)
            if cfg.corrective_label == "tracking":
                lat = rng.normal(0.0, cfg.corrective_lateral_std_m, m)
                th = demo.ref.pose[starts, 2]
                pose0 = demo.ref.pose[starts].copy()
                pose0[:, 0] += along * np.cos(th) - lat * np.sin(th)
                pose0[:, 1] += along * np.sin(th) + lat * np.cos(th)
                pose0[:, 2] += dth
                rows = slice((1 + c) * m, (2 + c) * m)
                X[rows] = [to_robot_frame(demo.views[t], p) for t, p in zip(starts, pose0, strict=True)]
                Y[rows] = tracking_labels(pose0, demo.ref.pose, vw, starts, horizon, dt, cfg.corrective_gains)
                continue
            for i, t in enumerate(starts):
                x, y, th = demo.ref.pose[t]
                pose = np.array([x + along[i] * np.cos(th), y + along[i] * np.sin(th), th + dth[i]])
                j = (1 + c) * m + i
                X[j] = to_robot_frame(demo.views[t], pose)
                a_k, th_k = along[i] * decay, dth[i] * decay
                Y[j, :, 0] = vw[t : t + horizon, 0] * np.cos(th_k) - a_k / tau
                Y[j, :, 1] = vw[t : t + horizon, 1] - th_k / tau
    return X, Y


#: The labels' bounds: the planner's own (PlannerConfig's v_min, v_max, w_max).
LABEL_V_RANGE = (PlannerConfig.v_min, PlannerConfig.v_max)
LABEL_W_MAX = PlannerConfig.w_max


def tracking_labels(
    pose0: np.ndarray,
    ref_pose: np.ndarray,
    ref_vw: np.ndarray,
    starts: np.ndarray,
    horizon: int,
    dt: float,
    gains: tuple[float, float, float],
) -> np.ndarray:
    """(M, T, 2): the (v, w) of M unicycles started at `pose0` (M, 3) at ticks `starts`, each tracking
    the reference poses `ref_pose[starts + k]` (k < T) under Kanayama's law (see DemoConfig)."""
    kx, ky, kth = gains
    x = np.array(pose0, dtype=float)
    out = np.empty((len(x), horizon, 2))
    for k in range(horizon):
        r = ref_pose[starts + k]
        vr, wr = ref_vw[starts + k, 0], ref_vw[starts + k, 1]
        dx, dy = r[:, 0] - x[:, 0], r[:, 1] - x[:, 1]
        c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
        ex, ey = c * dx + s * dy, -s * dx + c * dy
        eth = wrap(r[:, 2] - x[:, 2])
        v = np.clip(vr * np.cos(eth) + kx * ex, *LABEL_V_RANGE)
        w = np.clip(wr + vr * (ky * ey + kth * np.sin(eth)), -LABEL_W_MAX, LABEL_W_MAX)
        out[:, k, 0], out[:, k, 1] = v, w
        mid = x[:, 2] + 0.5 * w * dt  # midpoint heading: exact enough over one 28 ms tick
        x[:, 0] += v * dt * np.cos(mid)
        x[:, 1] += v * dt * np.sin(mid)
        x[:, 2] += w * dt
    return out


@dataclass
class DemoSet:
    X: np.ndarray
    Y: np.ndarray
    sources: list[str]
    files: list[str]


def build_split(split: str, cfg: DemoConfig, progress: bool = True) -> DemoSet:
    """All windows of one split: walking trials under every profile, ETH/UCY tracks one profile each."""
    from tqdm import tqdm

    walks = walking_sources(split)
    tracks = ethucy_sources(split, cfg)
    if split == "train" and len(tracks) > cfg.max_ethucy_train:
        rng = np.random.default_rng(cfg.seed)
        idx = sorted(rng.choice(len(tracks), cfg.max_ethucy_train, replace=False))
        tracks = [tracks[i] for i in idx]
    jobs = [(s, p) for s in walks for p in cfg.profiles]
    jobs += [(s, cfg.profiles[i % len(cfg.profiles)]) for i, s in enumerate(tracks)]
    xs, ys, names = [], [], []
    for i, (src, prof) in enumerate(tqdm(jobs, desc=f"demos {split}", disable=not progress, leave=False)):
        demo = make_demo(src, prof, cfg, seed=cfg.seed + i)
        # corrective copies teach; the held-out windows score the reference's own behaviour
        wcfg = cfg if split == "train" else None
        X, Y = windows(demo, cfg.horizon, cfg.window_stride, wcfg, seed=cfg.seed + 104729 + i)
        xs.append(X)
        ys.append(Y)
        names.append(f"{src.name}@{prof}")
    files = sorted({str(s.file) for s in walks + tracks})
    return DemoSet(np.concatenate(xs), np.concatenate(ys), names, files)


def config_dict(cfg: DemoConfig) -> dict:
    d = asdict(cfg)
    d["walking_holdout"] = list(WALKING_HOLDOUT)
    d["walking_held_out_with_subjects"] = list(splits.POLICY_HELD_OUT)
    d["ethucy_files"] = list(ETHUCY_FILES)
    d["input_source"] = INPUT_SOURCES[cfg.input]
    if cfg.input == "forecast":
        d["humim_sha256"] = humim_sha256()  # the demos change with the forecaster
    return d
