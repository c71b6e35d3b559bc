"""The kinematic baseline's tuned gains on disk: `hilo eval following --tune-kinematic` writes them,
the evaluation and `hilo planner` in kinematic mode read them."""

from __future__ import annotations

import json
from pathlib import Path

from hilo.algorithms.planner import KinematicGains

KINEMATIC_FILE = Path(__file__).resolve().parent / "weights" / "kinematic_gains.json"


def load_kinematic_gains(path: Path = KINEMATIC_FILE) -> KinematicGains:
    """The tuned gains when `--tune-kinematic` has written them, else the dataclass defaults."""
    if path.exists():
        return KinematicGains(**json.loads(path.read_text())["gains"])
    return KinematicGains()
