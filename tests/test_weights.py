"""Weights packages: every check a receiver makes, and the disk round trip."""

from __future__ import annotations

import pytest
import torch

from hilo.models import weights as w
from hilo.models.weights_msg import from_message, to_message


def _build(arch):
    return torch.nn.Linear(arch["n_in"], arch["n_out"])


def _pkg(version=1):
    torch.manual_seed(0)
    net = _build({"n_in": 3, "n_out": 2})
    return w.pack("policy", {"n_in": 3, "n_out": 2}, net.state_dict(), version, {"test_l1_m": 0.1})


def test_round_trip_through_message_and_disk(tmp_path):
    priv, pub = w.generate_key()
    pkg = w.sign(_pkg(), priv, "learner")
    msg = to_message(pkg)
    back = from_message(type(msg).FromString(msg.SerializeToString()))
    net = w.verify(back, _build, expected_model="policy", trusted_keys={"learner": pub})
    from safetensors.torch import load as st_load

    assert torch.equal(net.weight, st_load(pkg.safetensors)["weight"])
    w.save(back, tmp_path)
    again = w.load(tmp_path, "policy")
    assert again.sha256 == pkg.sha256 and again.signature == pkg.signature
    w.verify(again, _build, expected_model="policy", trusted_keys={"learner": pub})


@pytest.mark.parametrize("reason", ["model", "sha256", "signature", "finite", "shape", "untrusted"])
def test_each_check_rejects(reason):
    priv, pub = w.generate_key()
    trusted = {"learner": pub}
    pkg = w.sign(_pkg(), priv, "learner")
    expected = "policy"
    if reason == "model":
        expected = "humim"
    elif reason == "sha256":
        pkg.safetensors = pkg.safetensors[:-1] + bytes([pkg.safetensors[-1] ^ 1])
    elif reason == "signature":
        pkg.version += 1  # the signature covers the version
    elif reason == "untrusted":
        other_priv, _ = w.generate_key()
        pkg = w.sign(pkg, other_priv, "mallory")
    elif reason == "finite":
        bad = torch.nn.Linear(3, 2).state_dict()
        bad["weight"][0, 0] = float("nan")
        pkg = w.sign(w.pack("policy", {"n_in": 3, "n_out": 2}, bad, 2), priv, "learner")
    elif reason == "shape":
        other = torch.nn.Linear(4, 2).state_dict()
        pkg = w.sign(w.pack("policy", {"n_in": 3, "n_out": 2}, other, 2), priv, "learner")
    with pytest.raises(w.WeightsRejected) as e:
        w.verify(pkg, _build, expected_model=expected, trusted_keys=trusted)
    assert e.value.reason == {"untrusted": "signature"}.get(reason, reason)


@pytest.mark.parametrize("change", ["bytes", "model", "version", "architecture", "metrics"])
def test_signature_covers_everything_that_travels_with_the_bytes(change):
    """A signed package changed after signing so that it is consistent in itself (other bytes with
    their own sha256, a model renamed to what the receiver expects, a newer version, an architecture
    that still builds, other metrics): it passes every check but the signature, which refuses it."""
    priv, pub = w.generate_key()
    pkg = w.sign(_pkg(), priv, "learner")
    expected = "policy"
    if change == "bytes":
        torch.manual_seed(1)
        other = w.pack("policy", {"n_in": 3, "n_out": 2}, _build({"n_in": 3, "n_out": 2}).state_dict(), 1)
        assert other.sha256 != pkg.sha256
        pkg.safetensors, pkg.sha256 = other.safetensors, other.sha256
    elif change == "model":
        pkg.model = expected = "humim"
    elif change == "version":
        pkg.version += 1
    elif change == "architecture":
        pkg.architecture = {**pkg.architecture, "note": "changed after signing"}
    else:
        pkg.metrics = {**pkg.metrics, "predicted_cost": -1.0}
    w.verify(pkg, _build, expected_model=expected)  # without keys nothing else tells
    with pytest.raises(w.WeightsRejected, match="bad signature from 'learner'") as e:
        w.verify(pkg, _build, expected_model=expected, trusted_keys={"learner": pub})
    assert e.value.reason == "signature"


@pytest.mark.parametrize("change", ["missing", "extra"])
def test_a_missing_or_an_extra_tensor_is_refused(change):
    """The tensors must fit the architecture exactly: a missing one would leave the freshly built
    module's initial values in use, an extra one would be ignored."""
    tensors = dict(_build({"n_in": 3, "n_out": 2}).state_dict())
    if change == "missing":
        del tensors["bias"]
    else:
        tensors["scale"] = torch.ones(2)
    pkg = w.pack("policy", {"n_in": 3, "n_out": 2}, tensors, 1)
    with pytest.raises(w.WeightsRejected, match=r"weights rejected \(shape\)") as e:
        w.verify(pkg, _build, expected_model="policy")
    assert e.value.reason == "shape"
    assert ('"bias"' if change == "missing" else '"scale"') in str(e.value)  # the message names the key


def test_an_architecture_is_sized_on_no_memory_before_its_tensors_are_compared():
    """A 68 B package whose architecture asked for two LSTMs of 8192 had the receiver allocate 3.3 GB
    (8.9 s) before the shapes were compared. Now the architecture is built on the meta device first,
    and for real only when its tensors are the ones shipped."""
    devices = []

    def build(arch):
        devices.append(torch.empty(1).device.type)  # where this build puts its tensors
        return _build(arch)

    small = dict(_build({"n_in": 3, "n_out": 2}).state_dict())
    huge = w.pack("policy", {"n_in": 300_000, "n_out": 2}, small, 1)
    with pytest.raises(w.WeightsRejected, match="differ from those shipped"):
        w.verify(huge, build, expected_model="policy")
    assert devices == ["meta"]
    devices.clear()
    w.verify(w.pack("policy", {"n_in": 3, "n_out": 2}, small, 1), build, expected_model="policy")
    assert devices == ["meta", "cpu"]
