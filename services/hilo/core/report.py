"""Output of every `hilo eval ...` and `hilo bench ...`: a readable table, and with --json one last line
`{"metrics": {...}, "run": {...}}` (DESIGN.md, "Command-line conventions")."""

from __future__ import annotations

import hashlib
import json
import math
import numbers
import platform
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

UNIT_SUFFIXES = (
    "_m", "_mps", "_radps", "_us", "_ms", "_s", "_frac", "_pct", "_ratio", "_count", "_cost",
)  # fmt: skip


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while b := f.read(chunk):
            h.update(b)
    return h.hexdigest()


def _installed_version(dist: str) -> str:
    """A distribution's installed version ("?" if unknown): zenoh's module has no __version__."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "?"


def run_info(
    config: Mapping[str, Any] | None = None,
    files: Iterable[str | Path] = (),
    seeds: Sequence[int] | int | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The `run` block: configuration, data files with sha256, seeds, versions, machine."""
    import numpy

    versions = {"python": platform.python_version(), "numpy": numpy.__version__}
    for mod, dist in (("torch", "torch"), ("zenoh", "eclipse-zenoh"), ("scipy", "scipy")):
        m = sys.modules.get(mod)
        if m is not None:
            versions[mod] = getattr(m, "__version__", None) or _installed_version(dist)
    from hilo import __version__

    versions["hilo"] = __version__
    return {
        "config": dict(config or {}),
        "files": {str(f): sha256_file(f) for f in files},
        "seeds": seeds,
        "versions": versions,
        "machine": {"node": platform.node(), "cpu": platform.processor() or platform.machine()},
        **extra,
    }


def _is_number(v: Any) -> bool:
    """An int or float (numpy's and torch's scalars too); NaN is one (it prints as null: see emit)."""
    if hasattr(v, "item") and callable(v.item) and getattr(v, "ndim", 0) == 0:
        v = v.item()
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _check_value(name: str, v: Any) -> None:
    if isinstance(v, Mapping):
        raise ValueError(f"metric table {name!r} is nested deeper than one level: name its rows a/b/c")
    if isinstance(v, list | tuple):
        bad = [x for x in v if not _is_number(x)]
        if bad:
            raise ValueError(f"metric {name!r}: a series holds numbers only, not {bad[0]!r}")
    elif not _is_number(v):
        raise ValueError(f"metric {name!r} is {v!r}, not a number")
    if not name.rsplit(".", 1)[-1].endswith(UNIT_SUFFIXES):
        raise ValueError(f"metric {name!r} does not end in a unit suffix {UNIT_SUFFIXES}")


def check_metric_names(metrics: Mapping[str, Any]) -> None:
    """The shape DESIGN.md sets: a name that ends in its unit maps to a number or a list of numbers;
    any other name is a table, one map of such names to such values, nested no deeper (a table of
    tables is `flatten_tables`'d into rows named by their path). Raises ValueError naming the metric."""
    for k, v in metrics.items():
        if isinstance(v, Mapping):
            for name, x in v.items():
                _check_value(f"{k}.{name}", x)
        else:
            _check_value(k, v)


def flatten_tables(metrics: Mapping[str, Any], sep: str = "/") -> dict[str, Any]:
    """One level of tables: the numbers (and series) of a map nested at path a.b.c become the row
    `"a/b/c"`; the leaves at the top stay there. `{"eth": {"humim": {"ade_m": 1}}}` ->
    `{"eth/humim": {"ade_m": 1}}`. Every figure is kept; a map that holds only maps gives no row."""
    out: dict[str, Any] = {}

    def rows(path: str, m: Mapping[str, Any]) -> None:
        row = {str(k): v for k, v in m.items() if not isinstance(v, Mapping)}
        if row:
            if path in out:
                raise ValueError(f"metric row {path!r} would be written twice")
            out[path] = row
        for k, v in m.items():
            if isinstance(v, Mapping):
                rows(f"{path}{sep}{k}", v)

    for k, v in metrics.items():
        if isinstance(v, Mapping):
            rows(str(k), v)
        else:
            out[str(k)] = v
    return out


def _clean(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if hasattr(v, "item") and callable(v.item):  # numpy / torch scalars
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def format_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> str:
    if not rows:
        return "(no rows)"
    columns = list(columns or rows[0].keys())

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    cells = [[fmt(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    line = "  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join([line, sep, *body])


def emit(
    metrics: Mapping[str, Any],
    run: Mapping[str, Any],
    *,
    as_json: bool,
    text: str | None = None,
    out=None,
) -> None:
    """Print the readable text (or a table of the flat metrics), then, with as_json, the JSON line."""
    out = out or sys.stdout
    check_metric_names(metrics)
    if text is None:
        flat = [{"metric": k, "value": v} for k, v in metrics.items() if not isinstance(v, Mapping)]
        text = format_table(flat) if flat else ""
    if text:
        print(text, file=out)
    if as_json:
        print(json.dumps({"metrics": _clean(metrics), "run": _clean(run)}), file=out)
    out.flush()
