"""The `run` block of every `--json` (DESIGN.md, "Command-line conventions"): its versions."""

from __future__ import annotations

from importlib.metadata import version


def test_versions_name_zenoh_though_its_module_has_no_version_attribute():
    """bench bus and bench chain, the two benches that measure Zenoh, said "zenoh": "?"."""
    import hilo.core.bus  # noqa: F401  (imports zenoh)
    from hilo.core.report import run_info

    assert run_info()["versions"]["zenoh"] == version("eclipse-zenoh") != "?"
