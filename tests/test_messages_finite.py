"""Finiteness checks of every float a message can hold, whatever its nesting (messages.validate)."""

from __future__ import annotations

import numpy as np
import pytest

from hilo.core import messages as m


def _stamped(msg):
    msg.header.source_stamp_ns = m.now_ns()
    return msg


def _rollouts(xy) -> m.Rollouts:
    """A stamped planner Rollouts whose sampled_xy (a long packed float field, number 4) holds `xy`."""
    n = len(xy) // 20
    return _stamped(m.Rollouts(n_samples=n, horizon=10, sampled_xy=list(xy)))


def _invalid(msg) -> str:
    with pytest.raises(m.InvalidMessage) as e:
        m.validate(msg)
    return e.value.kind + " " + e.value.detail


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_found_in_every_kind_of_field(bad):
    cmd = _stamped(m.VelocityCommand(v=bad))  # scalar
    assert _invalid(cmd) == "non_finite hilo.v1.VelocityCommand.v"
    t = _stamped(m.Transition(robot_state=[0.0, 1.0, bad]))  # short repeated
    assert _invalid(t) == "non_finite hilo.v1.Transition.robot_state"
    xy = np.zeros(520, dtype=np.float32)
    xy[300] = bad
    assert _invalid(_rollouts(xy)) == "non_finite hilo.v1.Rollouts.sampled_xy"  # long repeated
    h = _stamped(m.HumanState(confidence=0.5))
    h.com.vx = bad  # nested message
    assert _invalid(h) == "non_finite hilo.v1.HumanCoM.vx"
    f = _stamped(m.HumanForecast(dt=0.028))
    f.states.add().x = 1.0
    f.states.add().y = bad  # repeated nested message
    assert _invalid(f).startswith("non_finite hilo.v1.")
    w = _stamped(m.Health(service="s"))
    w.rate_in_hz["k"] = bad  # map of doubles
    assert _invalid(w) == "non_finite hilo.v1.Health.rate_in_hz"


def test_finite_messages_and_beams_without_return_pass():
    m.validate(_stamped(m.Transition(robot_state=[0.1] * 7, cost=1.0)))
    m.validate(_rollouts([0.01] * 4000))
    # raw EMG: a sample the device could not read is data for the EMG service's health monitor
    emg = _stamped(m.EmgRawBlock(sample_rate_hz=250.0, channels=["a", "b"], samples=[0.01] * 4000))
    emg.samples[7] = float("nan")
    m.validate(emg)
    w = _stamped(m.Health(service="s"))
    w.rate_in_hz["k"] = 10.0
    w.dropped["x"] = 3
    m.validate(w)
    scan = _stamped(m.LaserScan(angle_increment=0.01, range_min=0.0, range_max=30.0))
    scan.ranges.extend([1.0, float("nan"), float("inf")] * 300)  # no return: data, not corruption
    m.validate(scan)
    scan.ranges[4] = -1.0
    assert _invalid(scan) == "out_of_range negative range"


def test_huge_finite_values_whose_sum_overflows_pass():
    # short fields are screened by one sum: finite doubles can overflow it, and must still pass
    h = _stamped(m.HumanState(confidence=0.5, covariance=[1.7e308] * 16))
    m.validate(h)
    h.covariance[3] = float("nan")
    assert _invalid(h) == "non_finite hilo.v1.HumanState.covariance"


# -- long packed fields checked in the bytes they were parsed from (messages.wire_floats) -----------------
def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        out.append((n & 0x7F) | (0x80 if n > 0x7F else 0))
        n >>= 7
        if not n:
            return bytes(out)


def test_wire_floats_is_the_decoded_field_packed_split_or_not_at_all():
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal(700).astype(np.float32), rng.standard_normal(300).astype(np.float32)
    first = _stamped(m.EmgRawBlock(sample_rate_hz=250.0, channels=["a", "b"], samples=a.tolist()))
    payload = first.SerializeToString()
    view = m.wire_floats(payload, 4, "<f4", 700)
    np.testing.assert_array_equal(view, a)
    assert m.wire_floats(payload, 4, "<f4", 699) is None  # a count that the bytes do not hold
    # Two serialised messages back to back parse as one, the field's two packed runs concatenated.
    both = payload + m.EmgRawBlock(samples=b.tolist()).SerializeToString()
    parsed = m.EmgRawBlock.FromString(both)
    np.testing.assert_array_equal(m.float_array(parsed, "samples", both), np.concatenate([a, b]))
    # The same values unpacked (one tag per element), which parsers must accept: no fast view.
    unpacked = b"".join(_varint(4 << 3 | 5) + x.tobytes() for x in a)
    assert list(m.EmgRawBlock.FromString(unpacked).samples) == a.tolist()
    assert m.wire_floats(unpacked, 4, "<f4", 700) is None
    assert m.wire_floats(payload[:-3], 4, "<f4", 700) is None  # cut short


@pytest.mark.parametrize("where", [0, 1999, 3999])
def test_non_finite_in_a_long_field_found_from_the_payload_and_from_an_odd_encoding(where):
    samples = np.full(4000, 0.01, dtype=np.float32)
    samples[where] = np.nan
    e = _rollouts([])
    e.n_samples = 200
    packed = e.SerializeToString() + m.Rollouts(sampled_xy=samples.tolist()).SerializeToString()
    unpacked = e.SerializeToString() + b"".join(_varint(4 << 3 | 5) + x.tobytes() for x in samples)
    for payload in (packed, unpacked):
        msg = m.Rollouts.FromString(payload)
        with pytest.raises(m.InvalidMessage, match="non_finite"):
            m.validate(msg, payload=payload)
    fine = e.SerializeToString() + m.Rollouts(sampled_xy=[0.01] * 4000).SerializeToString()
    m.validate(m.Rollouts.FromString(fine), payload=fine)


def test_negative_range_found_from_the_payload():
    scan = _stamped(m.LaserScan(angle_increment=0.01, range_min=0.0, range_max=30.0))
    scan.ranges.extend([1.0, float("nan"), float("inf")] * 300)
    payload = scan.SerializeToString()
    m.validate(m.LaserScan.FromString(payload), payload=payload)
    scan.ranges[700] = -0.5
    payload = scan.SerializeToString()
    with pytest.raises(m.InvalidMessage, match="negative range"):
        m.validate(m.LaserScan.FromString(payload), payload=payload)


def test_huge_but_finite_values_pass_the_byte_screen_and_are_decided_exactly():
    samples = np.full(4000, 0.01, dtype=np.float32)
    samples[[5, 6]] = [3.0e38, -2.0e38]  # top byte 0x7F / 0xFF like a non-finite one
    msg = _rollouts(samples.tolist())
    payload = msg.SerializeToString()
    m.validate(m.Rollouts.FromString(payload), payload=payload)
    samples[3999] = np.inf
    msg.ClearField("sampled_xy")
    msg.sampled_xy.extend(samples.tolist())
    payload = msg.SerializeToString()
    with pytest.raises(m.InvalidMessage, match="non_finite"):
        m.validate(m.Rollouts.FromString(payload), payload=payload)
