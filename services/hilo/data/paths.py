"""Where the real recorded data is found: `HILO_DATA`, else `../shared/data` beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[3]


class DataNotFound(FileNotFoundError):
    pass


#: The sets the shared data holds (its README): a folder without them is not the data.
DATA_SETS = ("emg", "ethucy", "legtracker", "walking")


def data_root() -> Path:
    """The shared data folder: `HILO_DATA` when set (no other place is tried then: a wrong setting
    must not be hidden by a copy found elsewhere), else `../shared/data` beside the checkout; raises
    DataNotFound saying where it looked."""
    env = os.environ.get("HILO_DATA")
    if env:
        if Path(env).is_dir():
            return Path(env)
        raise DataNotFound(f"real data not found: HILO_DATA={env} is not a folder")
    beside = REPO_ROOT.parent / "shared" / "data"
    if beside.is_dir():
        return beside
    raise DataNotFound(
        f"real data not found; set HILO_DATA or lay shared/data beside the checkout (looked in: {beside})"
    )


def missing_sets(root: Path) -> list[str]:
    """The sets of `DATA_SETS` that `root` lacks. The tests' `shared_data` fixture takes a folder that
    lacks any of them for no copy of the shared data and skips (fails under CI): a partial copy could
    run some tests, but each would then fail on its own missing file instead of skipping."""
    return [s for s in DATA_SETS if not (root / s).is_dir()]


def data_path(*parts: str) -> Path:
    p = data_root().joinpath(*parts)
    if not p.exists():
        raise DataNotFound(f"{p} does not exist")
    return p
