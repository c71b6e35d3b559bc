import math

import numpy as np
import pytest

from hilo.algorithms.assisted_arm import (
    ArmConfig,
    ArmPhysics,
    AssistedArmEnv,
    EmgSynthConfig,
    EmgSynthesizer,
    EmgTexture,
)
from hilo.algorithms.emg_processing import EmgProcessor, envelope_sums


@pytest.fixture(scope="module")
def env(shared_data):
    return AssistedArmEnv(ArmConfig(synth=EmgSynthConfig(texture="uci")), seed=0)


def test_physics_terminal_speed_and_gravity():
    ph = ArmPhysics()
    for _ in range(5000):  # 20 s: time constant I/b = 2 s
        ph.step(1.0, 0.004)
    assert ph.theta_dot == pytest.approx(1.0 / 0.5, rel=1e-3)
    g = ArmPhysics(ArmConfig(gravity=True))
    g.step(0.0, 0.004)
    assert g.theta_dot < 0  # horizontal link falls
    assert ArmPhysics().gravity_torque(0.0) == 0.0  # paper: horizontal plane by default


def test_interface(env):
    x = env.reset()
    assert env.control_dt == 0.1 and x.shape == (4,)
    assert x[0] == 0.0 and x[1] == 0.0
    # paper's mu_0 E = 1.5; one window of real texture varies by sd ~0.25 about it from reset to reset
    assert abs(x[2] - 1.5) < 0.8 and abs(x[3] - 1.5) < 0.8
    y = env.step(0.0)
    assert y.shape == (4,) and np.all(np.isfinite(y))
    assert len(env.trace["t"]) == 25 and env.trace["t"][-1] == pytest.approx(0.1)
    pr, pl = env.percent_mvc()
    assert pr == pytest.approx(100 * y[2] / env.e_mvc) and pl == pytest.approx(100 * y[3] / env.e_mvc)
    # E is eq. 25 over this period's 25 raw samples, through the causal chain
    assert np.array(env.trace["raw"]).shape == (25, 2)


def test_action_is_clipped_and_seeded(shared_data):
    cfg = ArmConfig(synth=EmgSynthConfig(texture="uci"))
    a, b = AssistedArmEnv(cfg, seed=5), AssistedArmEnv(cfg, seed=5)
    a.reset(), b.reset()
    np.testing.assert_array_equal(a.step(100.0), b.step(10.0))
    # another seed: the same step from the same start gives another state (noise and texture differ)
    c, d = AssistedArmEnv(cfg, seed=6), AssistedArmEnv(cfg, seed=5)
    c.reset(), d.reset()
    assert not np.array_equal(c.step(10.0), d.step(10.0))


def test_synthesizer_scaling(shared_data):
    e_mvc = 5.0
    syn = EmgSynthesizer(e_mvc, EmgSynthConfig(texture="uci"), seed=1)
    for a in (0.0, 0.3, 0.8):
        raw = syn.block(a, a, 250 * 20)
        e = envelope_sums(EmgProcessor(250.0, 2).rectify(raw)[250:])
        if a == 0:  # a relaxed muscle reads near zero (the recording's electrode noise floor)
            assert np.all(e.mean(axis=0) / e_mvc < 0.05)
        else:
            np.testing.assert_allclose(e.mean(axis=0), a * e_mvc, rtol=0.1)
            cv = e.std(axis=0) / e.mean(axis=0)
            assert np.all((cv > 0.05) & (cv < 0.6))  # real texture: E fluctuates, but not wildly


@pytest.mark.parametrize("window", [25, 75, 125])
def test_every_carrier_lasts_seconds_and_no_window_puts_nan_in_the_state(shared_data, window):
    """The UCI biceps femoris is never clearly active: a threshold at 4x its own quiet level kept
    1.96 s of it, and at a demodulation window of 75 (125) samples 12 (0) samples: a NaN gain and
    a NaN state with no error (a crash). Each channel's upper half is seconds long at any window."""
    cfg = ArmConfig(synth=EmgSynthConfig(texture="uci", envelope_window=window))
    env = AssistedArmEnv(cfg, seed=0)
    lengths = [len(c) for c in env.synth.texture.carrier]
    assert min(lengths) >= cfg.synth.min_carrier_s * 250, lengths
    assert np.all(np.isfinite(env.synth._gain)) and np.all(env.synth._gain > 0)
    r = env.rollout(lambda x: 0.0, steps=5)
    assert np.all(np.isfinite(r["states"]))


def test_a_carrier_too_short_or_a_gain_not_finite_is_a_clear_error(shared_data, monkeypatch):
    with pytest.raises(ValueError, match=r"rectus femoris \(E_r\) carrier is \d+ samples.*min_carrier_s"):
        EmgSynthesizer(5.0, EmgSynthConfig(texture="uci", active_frac=0.05))
    # a flat carrier calibrates to an infinite gain: refused, not simulated
    flat = EmgTexture((np.ones(2500), np.zeros(2500)), np.ones(2500), 0.04, "flat")
    monkeypatch.setattr(EmgSynthesizer, "_load", staticmethod(lambda cfg, seed: flat))
    with pytest.raises(ValueError, match="E_l carrier gain"):
        EmgSynthesizer(5.0, EmgSynthConfig())


def _cv_over_slow_envelope(e: np.ndarray, upper_half: bool = False) -> np.ndarray:
    """Window-to-window CV of E against its own 0.7 s (7-window) moving mean; optionally where that
    mean is in its channel's upper half (the part of the recording the carriers come from)."""
    from scipy.ndimage import uniform_filter1d

    slow = uniform_filter1d(e, 7, axis=0, mode="nearest")
    keep = slow >= np.quantile(slow, 0.5, axis=0) if upper_half else np.ones(e.shape, bool)
    return np.array([(e[keep[:, ch], ch] / slow[keep[:, ch], ch]).std() for ch in range(e.shape[1])])


def test_synthetic_e_is_as_variable_as_the_real_recording(shared_data):
    """Demodulated over the 25 samples that E sums, each window's RMS was ~1 by construction: the CV
    of E at a constant activation was 0.10, under white noise's 0.17 and the real 0.18-0.19."""
    from hilo.algorithms.assisted_arm import UCI_FILE
    from hilo.data.paths import data_path

    real = np.loadtxt(data_path(*UCI_FILE), skiprows=7)[:, :2]
    cv_real = _cv_over_slow_envelope(EmgProcessor(1000.0, 2).process(real).envelope[10:], upper_half=True)
    syn = EmgSynthesizer(5.0, EmgSynthConfig(texture="uci", floor_scale=0.0), seed=1)
    e_syn = EmgProcessor(250.0, 2).process(syn.block(0.3, 0.3, 250 * 60)).envelope[10:]
    np.testing.assert_allclose(_cv_over_slow_envelope(e_syn), cv_real, rtol=0.15)
    assert np.all(e_syn.std(0) / e_syn.mean(0) > 0.15)


def _mean_mvc(env, policy, n=3):
    runs = [env.rollout(policy) for _ in range(n)]
    return np.mean([r["percent_mvc"].mean() for r in runs]), np.array([r["states"] for r in runs])


def test_unassisted_reach_and_assistance_lowers_emg(env):
    none_mvc, none_x = _mean_mvc(env, lambda x: 0.0)
    # unassisted the subject reaches pi/2 within 0.1 rad by the end of the 3 s horizon
    assert np.all(np.abs(none_x[:, -1, 0] - math.pi / 2) < 0.1)
    assert none_mvc > 15.0  # and it is an effort
    subj = env.subject
    help_mvc, help_x = _mean_mvc(env, lambda x: subj.intended_torque(x[0], x[1]))
    assert np.all(np.abs(help_x[:, -1, 0] - math.pi / 2) < 0.1)
    # a good assistive torque (what the subject itself needs) lets the EMG fall by a large factor
    assert help_mvc < 0.3 * none_mvc, (help_mvc, none_mvc)
    # ... and it falls because the subject has less to do: a torque against it raises the EMG
    oppose_mvc, _ = _mean_mvc(env, lambda x: -1.0)
    assert oppose_mvc > 1.1 * none_mvc


def test_runs_without_the_data():
    env = AssistedArmEnv(ArmConfig(synth=EmgSynthConfig(texture="gaussian")), seed=2)
    assert env.emg_texture_source == "gaussian"
    r = env.rollout(lambda x: 0.0, steps=5)
    assert r["states"].shape == (6, 4) and np.all(np.isfinite(r["states"]))


@pytest.mark.parametrize("k_l", [0.5, 0.25])
def test_a_subject_with_unequal_channel_gains_expects_no_robot_that_is_not_there(shared_data, k_l):
    """The subject split its command and judged its own torque with K_r for both channels: at
    K_l = 0.25 it came to expect +0.42 N m of a robot that never pushed, and ended 0.125 rad short."""
    env = AssistedArmEnv(ArmConfig(k_l=k_l, synth=EmgSynthConfig(texture="uci")), seed=0)
    for _ in range(3):
        env.reset()
        expected = []
        for _ in range(30):
            x = env.step(0.0)
            expected.append(env.subject.expected_assist_nm)
        assert abs(np.mean(expected[-10:])) < 0.15, expected[-10:]
        assert abs(x[0] - math.pi / 2) < 0.1


def test_gravity_warns_when_the_subject_cannot_hold_the_arm_and_a_light_link_reaches(shared_data, caplog):
    """With gravity the paper's 1 kg link takes 4.9 N m to hold horizontal, the subject's EMG makes
    1.9 N m at most: the arm fell to -2.6 rad with no word of why. Now a warning; 0.2 kg reaches."""
    with caplog.at_level("WARNING", logger="hilo.algorithms.assisted_arm"):
        heavy = AssistedArmEnv(ArmConfig(gravity=True, synth=EmgSynthConfig(texture="uci")), seed=0)
    assert any("unassisted the arm falls" in r.getMessage() for r in caplog.records)
    assert heavy.subject.strongest_net_torque_nm == pytest.approx(2.5 / 1.3)
    caplog.clear()
    with caplog.at_level("WARNING", logger="hilo.algorithms.assisted_arm"):
        light = AssistedArmEnv(
            ArmConfig(gravity=True, mass_kg=0.2, synth=EmgSynthConfig(texture="uci")), seed=0
        )
    assert not caplog.records
    for _ in range(3):
        r = light.rollout(lambda x: 0.0)
        assert abs(r["states"][-1, 0] - math.pi / 2) < 0.1
