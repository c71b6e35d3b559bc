"""Argument checks shared by the commands (first those that train and write files): bad input is refused when the
command line is read (argparse: one line, exit 2), not by a traceback after minutes of work, and never
by saving an untrained model over a good one (`--epochs -1` ran no epoch, exited 0 and replaced the
committed HuMIM; `--epochs 0` silently meant the default)."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Iterable
from pathlib import Path


class UsageError(Exception):
    """Bad input that a command finds past its command line's parsing (a folder without the files it
    names, an endpoint Zenoh refuses): `hilo`'s dispatcher prints the message as one line on stderr and
    exits 2, as argparse does for what it refuses. Only for the user's input: an internal error keeps
    its traceback."""


def _int_at_least(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(text, 1)


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _int_at_least(text, 0)


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text}")
    return value


def positive_floats(text: str) -> list[float]:
    """argparse type: comma-separated numbers > 0 (`1,2,4`), at least one."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError("expected comma-separated numbers > 0, got none")
    return [positive_float(p) for p in parts]


def existing_dir(text: str) -> Path:
    """argparse type: a folder that exists."""
    p = Path(text)
    if not p.is_dir():
        raise argparse.ArgumentTypeError(f"{p}: {'not a folder' if p.exists() else 'no such folder'}")
    return p


def existing_file(text: str) -> Path:
    """argparse type: a file that exists."""
    p = Path(text)
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"{p}: {'not a file' if p.exists() else 'no such file'}")
    return p


def choice_list(choices: Iterable[str]) -> Callable[[str], list[str]]:
    """argparse type: comma-separated names, each one of `choices` (`pendulum,assist`)."""
    allowed = tuple(choices)

    def parse(text: str) -> list[str]:
        names = [n.strip() for n in text.split(",") if n.strip()]
        bad = [n for n in names if n not in allowed]
        if bad or not names:
            raise argparse.ArgumentTypeError(
                f"{', '.join(bad) or 'none given'}: expected comma-separated names of {', '.join(allowed)}"
            )
        return names

    return parse


def key_expression(text: str) -> str:
    """argparse type: a key expression Zenoh accepts (`hilo/walker*` it refuses: within a chunk it writes
    `$*`). Checked when the command line is read: a tool that met it at subscribe crashed with Zenoh's
    traceback, and `hilo record` had created its file by then."""
    from hilo.core.bus import keyexpr_intersects  # Zenoh only for the commands that take one

    try:
        keyexpr_intersects(text, text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def torch_device(text: str) -> str:
    """argparse type: `auto`, `cpu`, `cuda`, `cuda:N` or `mps`, a GPU only where torch has one."""
    import torch

    if text == "auto":
        return text
    try:
        dev = torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(f"{text!r} is no torch device (auto, cpu, cuda, cuda:N)") from None
    if dev.type == "mps":
        if not torch.backends.mps.is_available():
            raise argparse.ArgumentTypeError(f"{text!r}: this torch has no MPS device; use auto or cpu")
        return text
    if dev.type not in ("cpu", "cuda"):
        raise argparse.ArgumentTypeError(f"{text!r}: only auto, cpu, cuda, cuda:N and mps are supported")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise argparse.ArgumentTypeError(
                f"{text!r}: this torch has no CUDA device (a CPU build, or no GPU); use auto or cpu"
            )
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise argparse.ArgumentTypeError(f"{text!r}: there are {torch.cuda.device_count()} CUDA devices")
    return text


def unwritable_dir(path: str | Path) -> str | None:
    """Why files cannot be written into the folder `path` (created if missing), or None."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"{p}: cannot create the folder ({e.strerror or e})"
    if not p.is_dir():
        return f"{p} is not a folder"
    if not os.access(p, os.W_OK | os.X_OK):
        return f"{p}: no permission to write there"
    return None
