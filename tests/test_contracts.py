"""Contracts: generated protobuf code is fresh, key expressions, message validation, configuration."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from hilo.core import config as configlib
from hilo.core import keys
from hilo.core import messages as m
from hilo.tools import protogen


def test_generated_code_is_not_stale():
    with tempfile.TemporaryDirectory() as tmp:
        fresh = protogen.generate(Path(tmp))
        assert fresh, "protoc generated nothing"
        for f in fresh:
            committed = protogen.SCHEMA_DIR / f.name
            assert committed.exists(), f"{f.name} is not committed: run `make proto`"
            assert committed.read_bytes() == f.read_bytes(), f"{f.name} is stale: run `make proto`"
        schemas = sorted(p.stem for p in protogen.SCHEMA_DIR.glob("*.proto"))
        generated = sorted(p.name.removesuffix("_pb2.py") for p in protogen.SCHEMA_DIR.glob("*_pb2.py"))
        assert schemas == generated, "a generated module has no schema (or the reverse)"


def test_every_bus_type_has_a_header_and_a_topic():
    topic_types = set(keys.TOPIC_TYPES.values())
    for t in m.BUS_TYPES:
        assert "header" in t.DESCRIPTOR.fields_by_name, t
        assert t in topic_types, f"{t.DESCRIPTOR.full_name} has no topic"


def test_keys():
    assert keys.key("walker1", keys.SCAN) == "hilo/walker1/scan"
    assert keys.weights("walker1", "policy") == "hilo/walker1/weights/policy"
    assert keys.type_for_key("hilo/walker1/weights/policy") is m.ModelWeights
    assert keys.type_for_key("hilo/arm1/emg/envelope") is m.EmgEnvelope
    assert keys.type_for_key("hilo/arm1/nonsense") is None
    assert keys.split("hilo/arm1/emg/raw") == ("arm1", "emg/raw")
    with pytest.raises(ValueError):
        keys.key("walker 1", keys.SCAN)
    with pytest.raises(ValueError):
        keys.key("walker1", "scans")


def _stamped(msg):
    msg.header.source_stamp_ns = m.now_ns()
    return msg


def test_validation_kinds():
    scan = _stamped(m.LaserScan(angle_increment=0.01, range_min=0.02, range_max=4.0))
    scan.ranges.extend([1.0, float("nan"), float("inf"), 2.0])
    m.validate(scan)  # beams without a return are data
    scan.ranges.append(-1.0)
    with pytest.raises(m.InvalidMessage) as e:
        m.validate(scan)
    assert e.value.kind == "out_of_range"
    with pytest.raises(m.InvalidMessage) as e:
        m.validate(m.VelocityCommand(v=1.0))
    assert e.value.kind == "missing_header"
    cmd = _stamped(m.VelocityCommand(v=float("inf")))
    with pytest.raises(m.InvalidMessage) as e:
        m.validate(cmd)
    assert e.value.kind == "non_finite"
    h = _stamped(m.HumanState(confidence=1.5))
    with pytest.raises(m.InvalidMessage) as e:
        m.validate(h)
    assert e.value.kind == "out_of_range"
    fc = _stamped(m.HumanForecast(dt=0.028))
    fc.states.add(x=float("nan"))
    with pytest.raises(m.InvalidMessage) as e:
        m.validate(fc)
    assert e.value.kind == "non_finite"
    with pytest.raises(m.InvalidMessage) as e:
        m.decode(b"\x00\x01", "application/protobuf;hilo.v1.Nope")
    assert e.value.kind == "unknown_type"


@dataclass
class _Inner:
    gain: float = 1.0
    names: list[str] = field(default_factory=list)


@dataclass
class _Outer:
    robot: str = "walker1"
    n: int = 3
    inner: _Inner = field(default_factory=_Inner)


def test_config_load_and_overrides(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('robot = "walker2"\n[inner]\ngain = 2\n')
    cfg = configlib.load(_Outer, f, ["n=7", "inner.names=['a', 'b']", "inner.gain=0.5"])
    assert cfg == _Outer(robot="walker2", n=7, inner=_Inner(gain=0.5, names=["a", "b"]))
    with pytest.raises(configlib.ConfigError, match="unknown key"):
        configlib.load(_Outer, None, ["nn=1"])
    with pytest.raises(configlib.ConfigError, match="expected an integer"):
        configlib.load(_Outer, None, ["n=1.5"])
    with pytest.raises(configlib.ConfigError, match="does not exist"):
        configlib.load(_Outer, tmp_path / "missing.toml")
    assert '"walker2"' in configlib.dump(cfg)


@dataclass
class _WithNested:
    inner: _Inner = field(default_factory=lambda: _Inner(gain=3.0, names=["x"]))


def test_config_override_of_a_nested_key_keeps_its_siblings():
    cfg = configlib.load(_WithNested, None, ["inner.names=['y']"])
    assert cfg.inner == _Inner(gain=3.0, names=["y"])


def test_cli_groups_list_their_commands_and_tools_show_the_command_typed(capsys):
    """`hilo bench --help` lists the bench commands (it was 'unknown command'); a tool's usage names the
    command as typed (`hilo sim walker`, not `hilo sim` or `hilo`)."""
    import pytest

    from hilo import cli

    assert cli.main(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    assert "bench bus" in out and "bench pilco" in out and "eval assist" not in out
    assert cli.main(["eval"]) == 2 and "eval following" in capsys.readouterr().err
    assert cli.main(["nope"]) == 2
    with pytest.raises(SystemExit):
        cli.main(["sim", "walker", "--help"])
    assert capsys.readouterr().out.startswith("usage: hilo sim walker ")
    with pytest.raises(SystemExit):
        cli.main(["eval", "tracking", "--help"])
    assert capsys.readouterr().out.startswith("usage: hilo eval tracking ")
