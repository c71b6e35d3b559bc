"""The project's own small recordings under `recordings/` (derived from permissively licensed data).

`recordings/ethucy_walk.csv`: a >= 30 s walking path for demos, two ETH/UCY pedestrian tracks of
the `univ` scene (students001.txt, pedestrians 126 and 25) chained: the second is rotated and
shifted so that it continues from the end of the first in its direction of travel, then the whole
is smoothed and resampled to 28 ms as `hilo.data.ethucy.to_walking` does. ETH/UCY via
StanfordASL/Trajectron-plus-plus, MIT licence. Rebuild with
`python -m hilo.data.recordings` (needs the shared data).

Pedestrian 25 is cut after its first 24 positions (9.2 s): it then brakes from 1.6 m/s and reverses
within a second, a turn on the spot that a person pushing a rollator cannot make (the reference
rollator would have to turn at up to 4.4 rad/s, the drive allows 1.2) and that no rollator follows.
The held-out ETH/UCY evaluation (`hilo eval following --ethucy`) keeps whatever turns its tracks have.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hilo.data import ethucy
from hilo.data.paths import REPO_ROOT
from hilo.data.trajectory import Trajectory

DEMO_WALK = REPO_ROOT / "recordings" / "ethucy_walk.csv"
#: (file, ((pedestrian, positions kept or None for all), ...)): see the module docstring
DEMO_SOURCE = ("students001.txt", ((126, None), (25, 24)))


def chain_tracks(tracks: list[ethucy.Track]) -> ethucy.Track:
    """Concatenate tracks so each continues from the previous one's end and heading."""
    xy = [tracks[0].xy]
    for tr in tracks[1:]:
        prev = xy[-1]
        d_prev = prev[-1] - prev[-2]
        d_next = tr.xy[1] - tr.xy[0]
        a = np.arctan2(d_prev[1], d_prev[0]) - np.arctan2(d_next[1], d_next[0])
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        moved = (tr.xy - tr.xy[0]) @ R.T
        # the first point of the next track lands one step (its own first step) past the end
        xy.append(prev[-1] + moved[1:])
    allxy = np.concatenate(xy)
    n = len(allxy)
    return ethucy.Track(
        file="+".join(t.file for t in tracks),
        ped_id=tracks[0].ped_id,
        frames=np.arange(n) * ethucy.FRAMES_PER_STEP,
        t=np.arange(n) * ethucy.STEP_S,
        xy=allxy,
    )


def build_demo_walk(path: Path = DEMO_WALK) -> Trajectory:
    fname, peds = DEMO_SOURCE
    tracks = ethucy.load_file(ethucy.raw_file(fname), min_steps=20)
    chosen = []
    for p, keep in peds:
        tr = max((t for t in tracks if t.ped_id == p), key=lambda t: t.duration_s)
        if keep is not None:
            tr = ethucy.Track(tr.file, tr.ped_id, tr.frames[:keep], tr.t[:keep], tr.xy[:keep])
        chosen.append(tr)
    traj = ethucy.to_walking(chain_tracks(chosen))
    path.parent.mkdir(parents=True, exist_ok=True)
    spans = ", ".join(f"ped {t.ped_id} frames {t.frames[0]}-{t.frames[-1]}" for t in chosen)
    header = [
        f"source=ETH/UCY {fname} (scene univ), {spans}; chained: each track rotated/shifted to continue the previous",
        "smoothing=cubic smoothing spline, half-power 0.5 Hz; resampled to 0.028 s; velocity = spline derivative",
        "licence=MIT, ETH/UCY pedestrian data via StanfordASL/Trajectron-plus-plus (c) 2020 Stanford Autonomous Systems Lab",
        "columns=t_s,x_m,y_m,vx_mps,vy_mps",
    ]
    data = np.column_stack([traj.t, traj.xy, traj.vxy])
    np.savetxt(path, data, fmt="%.4f", delimiter=",", header="\n".join(header), comments="# ")
    return load_demo_walk(path)


def load_demo_walk(path: Path = DEMO_WALK) -> Trajectory:
    meta = {}
    with open(path) as f:
        for line in f:
            if not line.startswith("#"):
                break
            k, _, v = line[1:].strip().partition("=")
            meta[k] = v
    d = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    vxy = d[:, 3:5] if d.shape[1] >= 5 else None  # a t,x,y file has no velocities
    return Trajectory(t=d[:, 0], xy=d[:, 1:3], vxy=vxy, source=str(path), meta=meta)


def main(argv: list[str] | None = None) -> int:
    """Rebuild recordings/ethucy_walk.csv from the shared ETH/UCY data."""
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--out", type=Path, default=DEMO_WALK)
    a = ap.parse_args(argv)
    tr = build_demo_walk(a.out)
    print(
        f"{a.out}: {tr.duration_s:.1f} s, {tr.path_length_m:.1f} m, median speed {np.median(tr.speed):.2f} m/s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
