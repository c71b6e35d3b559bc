"""The walking mocap trials of `walking/c3d/` (C3D.ORG samples) read with ezc3d.

What is taken from each trial:
- the pelvis centre: mean of the ASIS pair with the PSIS pair and/or the sacrum marker, as far as
  the trial has them (the same choice as `walking/pelvis_csv/`);
- per leg (L, R) the heel, ankle and knee markers, where the trial has them.

Marker names differ between labs. A label is normalised (a `Subject:` prefix dropped, upper case,
`_` and `.` removed), then split into side (leading R/L) and body part, which must be one of:
ASIS `ASI|ASIS`, PSIS `PSI|PSIS`, sacrum `SACR|SACRUM|VSAC` (no side), heel `HEE|HEEL|CAL`
(calcaneus), ankle `ANK|ANKLE|LMA` (lateral malleolus), knee `KNE|KNJNTLN|LKN` (knee joint line,
lateral knee). Coordinates are converted to metres (POINT:UNITS mm or m); z is up in all trials;
x, y are the lab's horizontal axes. Missing samples (NaN, or exactly 0,0,0 as some systems write
them) become NaN. A marker tracked in under 20 % of the frames counts as absent.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hilo.data.paths import data_path
from hilo.data.trajectory import LASER_PERIOD_S, bridge_gaps, lowpass

log = logging.getLogger(__name__)

C3D_DIR = ("walking", "c3d")
PARTS = {
    "ASIS": ("ASI", "ASIS"),
    "PSIS": ("PSI", "PSIS"),
    "HEEL": ("HEE", "HEEL", "CAL"),
    "ANKLE": ("ANK", "ANKLE", "LMA"),
    "KNEE": ("KNE", "KNJNTLN", "LKN"),
}
SACRUM = ("SACR", "SACRUM", "VSAC")
SIDES = ("L", "R")
MIN_TRACKED_FRAC = 0.2  # a marker tracked in fewer frames than this counts as absent


def normalise_label(label: str) -> str:
    return label.split(":")[-1].upper().replace("_", "").replace(".", "").strip()


def classify(label: str) -> tuple[str | None, str] | None:
    """(side, part) for a marker label, or None if it is none of the markers we use."""
    n = normalise_label(label)
    if n in SACRUM:
        return None, "SACRUM"
    if len(n) > 1 and n[0] in SIDES:
        body = n[1:]
        for part, names in PARTS.items():
            if body in names:
                return n[0], part
    return None


@dataclass
class Leg:
    """Marker positions (N, 3) in metres, NaN where missing; None where the trial lacks it."""

    heel: np.ndarray | None = None
    ankle: np.ndarray | None = None
    knee: np.ndarray | None = None
    labels: dict = field(default_factory=dict)

    @property
    def usable(self) -> bool:
        return self.heel is not None or self.ankle is not None

    def foot(self) -> np.ndarray:
        """The foot point for heel strikes: the heel marker, else the ankle."""
        return self.heel if self.heel is not None else self.ankle

    def shin(self, height_m: float) -> np.ndarray:
        """Horizontal (N, 2) position of the leg at `height_m` above the floor: linear between the
        ankle (or heel) and the knee marker by height, or the ankle/heel alone without a knee."""
        low = self.ankle if self.ankle is not None else self.heel
        if low is None:
            raise ValueError("leg has no heel or ankle marker")
        if self.knee is None:
            return low[:, :2].copy()
        dz = self.knee[:, 2] - low[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            a = np.clip((height_m - low[:, 2]) / dz, 0.0, 1.0)
        a = np.where(np.isfinite(a), a, 0.0)[:, None]
        return low[:, :2] + a * (self.knee[:, :2] - low[:, :2])


@dataclass
class Trial:
    name: str
    path: Path
    rate_hz: float
    units: str
    t: np.ndarray  # (N,) s from the first frame
    pelvis: np.ndarray  # (N, 2) m, NaN where missing
    pelvis_markers: list[str]
    legs: dict[str, Leg]  # 'L', 'R'

    @property
    def has_legs(self) -> bool:
        return all(s in self.legs and self.legs[s].usable for s in SIDES)

    def describe(self) -> dict:
        d = {
            "name": self.name,
            "rate_hz": self.rate_hz,
            "units": self.units,
            "frames": len(self.t),
            "duration_s": round(float(self.t[-1]), 3),
            "pelvis_markers": self.pelvis_markers,
            "pelvis_valid_frac": round(float(np.isfinite(self.pelvis[:, 0]).mean()), 3),
            "has_legs": self.has_legs,
        }
        for s in SIDES:
            leg = self.legs.get(s)
            d[f"{s}_markers"] = dict(leg.labels) if leg else {}
        return d


def _points_m(c) -> tuple[np.ndarray, list[str], float, str]:
    pts = np.asarray(c["data"]["points"][:3], dtype=float)  # 3 x M x N
    P = c["parameters"]["POINT"]
    labels = list(P["LABELS"]["value"])
    units = P["UNITS"]["value"][0].strip().lower() if P["UNITS"]["value"] else "mm"
    scale = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}.get(units, 1e-3)
    pts = pts * scale
    missing = np.all(pts == 0.0, axis=0)  # some systems write 0,0,0 for an occluded marker
    pts[:, missing] = np.nan
    return pts, labels, float(np.ravel(P["RATE"]["value"])[0]), units


def load_trial(path: Path | str) -> Trial:
    import ezc3d  # imported here: only the mocap loader needs it

    path = Path(path)
    c = ezc3d.c3d(str(path))
    pts, labels, rate, units = _points_m(c)
    n = pts.shape[2]
    found: dict[tuple[str | None, str], tuple[str, np.ndarray]] = {}
    for i, lab in enumerate(labels):
        k = classify(lab)
        if k is None:
            continue
        xyz = pts[:, i, :].T
        if np.isfinite(xyz[:, 0]).mean() < MIN_TRACKED_FRAC:
            continue  # a label without data (e.g. heel markers of gait-raw) is no marker
        # duplicate labels (some files list a marker twice): keep the better-tracked one
        if k in found and np.isfinite(found[k][1][:, 0]).sum() >= np.isfinite(xyz[:, 0]).sum():
            continue
        found[k] = (lab, xyz)
    pel = [found[(s, "ASIS")] for s in SIDES if (s, "ASIS") in found]
    pel += [found[(s, "PSIS")] for s in SIDES if (s, "PSIS") in found]
    if (None, "SACRUM") in found:
        pel.append(found[(None, "SACRUM")])
    if len(pel) < 3:
        raise ValueError(f"{path}: fewer than 3 pelvis markers ({[p[0] for p in pel]})")
    # a frame's pelvis centre needs every chosen marker: a partial mean would jump
    pelvis = np.mean(np.stack([p[1][:, :2] for p in pel]), axis=0)
    legs = {}
    for s in SIDES:
        leg = Leg()
        for part, attr in (("HEEL", "heel"), ("ANKLE", "ankle"), ("KNEE", "knee")):
            if (s, part) in found:
                lab, xyz = found[(s, part)]
                setattr(leg, attr, xyz)
                leg.labels[attr] = lab
        legs[s] = leg
    root = data_path(*C3D_DIR)
    try:
        name = str(path.relative_to(root).with_suffix(""))
    except ValueError:
        name = path.stem
    return Trial(
        name=name,
        path=path,
        rate_hz=rate,
        units=units,
        t=np.arange(n) / rate,
        pelvis=pelvis,
        pelvis_markers=[p[0] for p in pel],
        legs=legs,
    )


def trial_files() -> list[Path]:
    return sorted(data_path(*C3D_DIR).rglob("*.c3d"))


def pelvis_csv_name(path: Path | str) -> str:
    """The name of a C3D trial's pelvis CSV in walking/pelvis_csv/: its path under c3d/, folders joined
    by "__" and spaces as "_" (c3d/sample_00/Vicon Motion Systems/x y.c3d -> sample_00__Vicon_Motion_Systems__x_y)."""
    rel = Path(path).resolve().relative_to(data_path(*C3D_DIR).resolve()).with_suffix("")
    return "__".join(rel.parts).replace(" ", "_")


def load_all() -> list[Trial]:
    out = []
    for p in trial_files():
        try:
            out.append(load_trial(p))
        except ValueError as e:
            log.warning("skipping %s: %s", p, e)
    return out


@dataclass
class LegTrial:
    """A trial on the laser's grid, over the span where pelvis and both legs are tracked.

    `shin` (N, 2, 2): [leg L/R, xy] at `shin_height_m`; `foot` (N, 2, 2) heel (else ankle) xy,
    `foot_z` (N, 2) its height; `com`, `com_v` (N, 2)."""

    name: str
    t: np.ndarray
    com: np.ndarray
    com_v: np.ndarray
    shin: np.ndarray
    foot: np.ndarray
    foot_z: np.ndarray
    shin_height_m: float
    t_offset_s: float  # where the span starts in the trial's own time
    # Which markers `shin` comes from: "ankle-knee" (interpolated at shin_height_m on both legs), else
    # the low marker alone ("ankle" or "heel"): then `shin` is that marker, not the shin.
    shin_source: str = "ankle-knee"


def resample_legs(
    trial: Trial,
    period_s: float = LASER_PERIOD_S,
    shin_height_m: float = 0.35,
    cutoff_hz: float = 6.0,
    max_gap_s: float = 0.15,
) -> LegTrial:
    """Pelvis, shins and feet of a trial with legs, resampled together onto the 28 ms grid (gaps up to
    `max_gap_s` bridged, the longest fully tracked run kept, zero-phase 6 Hz low-pass, cubic
    spline). `shin_height_m` 0.35 m default: a laser on a rollator sees the legs below the knee."""
    from scipy.interpolate import CubicSpline

    if not trial.has_legs:
        raise ValueError(f"{trial.name} has no heel/ankle markers on both legs")
    cols = [trial.pelvis]
    for s in SIDES:
        cols.append(trial.legs[s].shin(shin_height_m))
    for s in SIDES:
        cols.append(trial.legs[s].foot())
    x = np.concatenate(cols, axis=1)  # 2 + 2 + 2 + 3 + 3
    t, x = bridge_gaps(trial.t, x, max_gap_s)
    xf = lowpass(x, trial.rate_hz, cutoff_hz)
    cs = CubicSpline(t, xf, axis=0)
    n = int(np.floor((t[-1] - t[0]) / period_s + 1e-9)) + 1
    tn = t[0] + period_s * np.arange(n)
    y, dy = cs(tn), cs(tn, 1)
    shin = np.stack([y[:, 2:4], y[:, 4:6]], axis=1)
    foot = np.stack([y[:, 6:8], y[:, 9:11]], axis=1)
    foot_z = np.stack([y[:, 8], y[:, 11]], axis=1)
    legs = [trial.legs[s] for s in SIDES]
    if all(leg.knee is not None for leg in legs):
        shin_source = "ankle-knee"
    else:
        shin_source = "ankle" if all(leg.ankle is not None for leg in legs) else "heel"
    return LegTrial(
        name=trial.name,
        t=tn - tn[0],
        com=y[:, :2],
        com_v=dy[:, :2],
        shin=shin,
        foot=foot,
        foot_z=foot_z,
        shin_height_m=shin_height_m,
        t_offset_s=float(tn[0]),
        shin_source=shin_source,
    )


def main(argv: list[str] | None = None) -> int:
    """Print which trials have which markers (one JSON line per trial)."""
    import json

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.parse_args(argv)
    for tr in load_all():
        print(json.dumps(tr.describe()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
