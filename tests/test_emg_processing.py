import numpy as np
import pytest

from hilo.algorithms.emg_processing import (
    EmgProcessingConfig,
    EmgProcessor,
    MvcCalibration,
    envelope_sums,
    filter_offline,
)


def _blocks(x, rng):
    i = 0
    while i < len(x):
        n = int(rng.integers(0, 97))  # includes empty and one-sample blocks
        yield x[i : i + n]
        i += n


@pytest.mark.parametrize("fs", [250.0, 1000.0, 1024.0, 300.0])
def test_blockwise_equals_whole(fs):
    rng = np.random.default_rng(3)
    x = (
        rng.standard_normal((int(4 * fs) + 13, 2)) * 0.1
        + 0.02 * np.sin(np.arange(int(4 * fs) + 13) / 7)[:, None]
    )
    whole = EmgProcessor(fs, 2).process(x)
    proc = EmgProcessor(fs, 2)
    parts = [proc.process(b) for b in _blocks(x, rng)]
    rect = np.concatenate([p.rectified for p in parts])
    env = np.concatenate([p.envelope for p in parts])
    ends = np.concatenate([p.envelope_end_index for p in parts])
    assert rect.shape == whole.rectified.shape
    np.testing.assert_allclose(rect, whole.rectified, rtol=0, atol=1e-12)
    np.testing.assert_allclose(env, whole.envelope, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(ends, whole.envelope_end_index)
    # eq. 25: each E is the sum of 25 consecutive rectified samples
    np.testing.assert_allclose(whole.envelope, envelope_sums(whole.rectified), atol=1e-12)
    # one output per 4 ms: sample k at input index k fs / 250, for every such index the input reached
    assert len(whole.rectified) == int((len(x) - 1) * 250 // fs) + 1


def _gain(f_hz, fs=250.0, mains=50.0):
    t = np.arange(int(8 * fs)) / fs
    x = np.sin(2 * np.pi * f_hz * t)[:, None]
    p = EmgProcessor(fs, 1, EmgProcessingConfig(mains_hz=mains))
    y = p.rectify(x)
    return y[4 * 250 :].max()  # steady state (after 4 s of output at 250 Hz), |sin| peak = amplitude


def test_notch_and_band():
    assert _gain(50.0) < 10 ** (-30 / 20)  # mains down by > 30 dB
    assert _gain(50.0, mains=None) > 0.8  # without the notch it would pass
    assert 0.85 < _gain(80.0) < 1.05  # in-band passes
    assert _gain(3.0) < 0.05  # motion artefact band removed
    assert _gain(60.0, mains=60.0) < 10 ** (-30 / 20)


def test_resampling_rejects_aliases():
    # 400 Hz at 1000 Hz would alias to 100 Hz at 250 Hz without the anti-alias filter
    fs = 1000.0
    t = np.arange(int(4 * fs)) / fs
    y = EmgProcessor(fs, 1).rectify(np.sin(2 * np.pi * 400 * t)[:, None])
    assert y[500:].max() < 0.01
    with pytest.raises(ValueError, match="below"):
        EmgProcessor(200.0, 1)


def test_non_integer_source_rate():
    """A 1024 Hz amplifier: the in-band passes as at 250 Hz, 400 Hz (an alias of 100 Hz) is rejected,
    and the offline (zero-phase) chain resamples it too."""
    assert 0.85 < _gain(80.0, fs=1024.0) < 1.05
    assert abs(_gain(80.0, fs=1024.0) - _gain(80.0)) < 0.05
    fs = 1024.0
    t = np.arange(int(4 * fs)) / fs
    y = EmgProcessor(fs, 1).rectify(np.sin(2 * np.pi * 400 * t)[:, None])
    assert y[500:].max() < 0.01
    off = filter_offline(np.sin(2 * np.pi * 80 * t), fs)
    assert len(off) == 1000 and 0.85 < np.abs(off[300:700]).max() < 1.05


def test_uci_envelope_is_sane(shared_data):
    d = np.loadtxt(shared_data / "emg" / "uci_lowerlimb_3Asen.txt", skiprows=7)
    pair = d[:, :2]
    out = EmgProcessor(1000.0, 2).process(pair)
    e = out.envelope
    assert len(e) == len(pair) // 100  # one E per 0.1 s
    assert np.all(np.isfinite(e)) and np.all(e >= 0)
    cal = MvcCalibration.from_envelopes(e)
    pct = cal.percent(e)
    assert pct.max() == pytest.approx(100.0)
    # rectus femoris relaxes between extensions: its floor is a small fraction of its peak
    assert np.percentile(pct[:, 0], 5) < 10
    assert np.percentile(pct[:, 0], 95) > 50
    # seated, the knee is held extended (small angle) by rectus femoris against gravity, and rests
    # flexed (about 87 deg) with it relaxed: E tells the two apart
    ang = d[50 : len(e) * 100 : 100, 4]
    assert np.median(e[ang < 20, 0]) > 5 * np.median(e[ang > 80, 0])
    # the causal chain agrees with the zero-phase offline one in envelope shape
    off = envelope_sums(np.abs(filter_offline(pair, 1000.0)))
    n = min(len(off), len(e))
    assert np.corrcoef(off[:n, 0], e[:n, 0])[0, 1] > 0.95


def test_mvc_calibration():
    e = np.array([[0.1, 0.2], [1.0, 0.5], [2.0, 4.0], [np.nan, 1.0]])
    cal = MvcCalibration.from_envelopes(e)
    np.testing.assert_allclose(cal.e_max, [2.0, 4.0])
    np.testing.assert_allclose(cal.percent([1.0, 1.0]), [50.0, 25.0])
    cal2 = MvcCalibration.from_envelopes(e, rest_percentile=0)
    np.testing.assert_allclose(cal2.percent([0.1, 0.2]), [0.0, 0.0])
    with pytest.raises(ValueError):
        MvcCalibration.from_envelopes(np.zeros((10, 2)))
