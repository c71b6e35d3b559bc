"""Forecast windows whose history is the leg tracker's output on simulated scans, and whose future is
the truth: the data the paper fine-tunes HuMIM on (it trains on motion capture, then on tracking data).

For one CoM path under one gait profile: the simulated user walks it, the laser on the reference
rollator (`hilo sim walker --base reference`) scans the legs, and the tracker's rollator preset
estimates the CoM state from the scans (`hilo.sensing.tracking_walking.run_trial`, with the base's
odometry, as `hilo sensing` gets it). A window at tick i: history = the tracker's states at
i..i+H-1 (all reported), future = the mocap CoM and its velocity at i+H..i+H+T-1; positions are
relative to the tracker's first history position, as the predictor makes them at run time. So a
model is scored on what it will really be given, against what really happened.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from tqdm import tqdm

from hilo.algorithms.walker_world.profiles import ProfileConfig
from hilo.algorithms.walker_world.user import user_from_trajectory
from hilo.data.trajectory import Trajectory
from hilo.sensing.tracking_walking import tracker_states


def tracked_pair(
    traj: Trajectory, profile: str = "normal", seed: int = 0, world_seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(est, truth), both (N, 4) [x, y, vx, vy] in the world frame at the scan ticks; est is NaN
    where the tracker reported no user."""
    user = user_from_trajectory(traj, profile=ProfileConfig(name=profile, seed=seed))
    est = tracker_states(user, world_seed)
    truth = np.concatenate([user.com, user.com_v], axis=1)
    n = min(len(est), len(truth))
    return est[:n], truth[:n]


def pair_windows(
    est: np.ndarray, truth: np.ndarray, history: int, horizon: int, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Windows with a fully reported history: hist (M, history, 4) from `est`, future (M, horizon, 4)
    from `truth`, positions relative to each window's first estimated position."""
    n = len(est) - history - horizon + 1
    if n <= 0:
        return np.zeros((0, history, 4)), np.zeros((0, horizon, 4))
    start = np.arange(0, n, stride)
    ok = np.isfinite(est).all(axis=1).astype(np.int64)
    reported = np.concatenate([[0], np.cumsum(ok)])
    start = start[(reported[start + history] - reported[start]) == history]
    hist = est[start[:, None] + np.arange(history)[None, :]].copy()
    fut = truth[start[:, None] + history + np.arange(horizon)[None, :]].copy()
    origin = hist[:, 0:1, 0:2].copy()
    hist[..., 0:2] -= origin
    fut[..., 0:2] -= origin
    return hist, fut


def tracked_windows(
    trajs: Iterable[Trajectory],
    history: int,
    horizon: int,
    profiles: Sequence[str] = ("normal",),
    seeds: Sequence[int] = (0,),
    stride: int = 1,
    desc: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Windows over every path x profile x seed (the seed draws the profile's randomness and the
    laser's noise); `normal` is run once per extra seed too, as its laser noise differs."""
    jobs = [(t, p, s) for t in trajs for p in profiles for s in seeds]
    hs, fs = [], []
    for traj, p, s in tqdm(jobs, desc=desc, disable=desc is None, leave=False):
        h, f = pair_windows(*tracked_pair(traj, p, s, world_seed=s), history, horizon, stride)
        hs.append(h)
        fs.append(f)
    if not hs:
        return np.zeros((0, history, 4)), np.zeros((0, horizon, 4))
    return np.concatenate(hs), np.concatenate(fs)
