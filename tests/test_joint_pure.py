"""Pure logic of the assisted joint's services: the emulator driven by an external simulator, the
sim's episode protocol, the EMG pipeline (rates, NaN, flat, MVC), the learner's transition filter,
the assist policy checks and its last good copy, the assist service's control step (a fake bus)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from support import StandInBus

from hilo.canbus import cansimple as cs
from hilo.canbus.odrive_emulator import ODriveAxisConfig, ODriveAxisEmulator
from hilo.emg.pipeline import EmgPipeline, MvcConfig, PipelineConfig
from hilo.emg.sources import EmgHealth
from hilo.learner.trainer import BufferConfig, TransitionBuffer
from hilo.models import assist_policy
from hilo.models import weights as wlib
from hilo.models.pilco import StateController


def test_emulator_external_dynamics_reports_the_simulators_state():
    ax = ODriveAxisEmulator(ODriveAxisConfig(node_id=2, external_dynamics=True, watchdog_enabled=False))
    ax.receive(
        cs.encode(cs.SetControllerMode(2, cs.ControlMode.TORQUE_CONTROL, cs.InputMode.PASSTHROUGH)), 0.0
    )
    ax.receive(cs.encode(cs.SetAxisState(2, cs.AxisState.CLOSED_LOOP_CONTROL)), 0.0)
    ax.receive(cs.encode(cs.SetInputTorque(2, 12.0)), 0.0)
    ax.step(0.05)
    assert ax.torque_nm == pytest.approx(10.0)  # the axis' own torque limit (20 A x 0.5 N m/A)
    assert ax.pos_rad == 0.0 and ax.vel_radps == 0.0  # its own load model does not move
    ax.set_state(1.2, -0.5)
    frames = ax.step(0.06)
    enc = [cs.decode(f) for f in frames if f.cmd == cs.Cmd.GET_ENCODER_ESTIMATES]
    assert enc and enc[-1].pos_rev == pytest.approx(1.2 / (2 * math.pi))
    assert enc[-1].vel_revps == pytest.approx(-0.5 / (2 * math.pi))


def test_joint_world_episodes_reset_the_arm():
    from hilo.algorithms.assisted_arm import ArmConfig, EmgSynthConfig
    from hilo.sim.joint import JointWorld, SimJointConfig

    cfg = SimJointConfig(arm=ArmConfig(synth=EmgSynthConfig(texture="gaussian")), episode_s=0.4, rest_s=0.1)
    w = JointWorld(cfg)
    assert w.pretensed and w.k == -25  # 0.1 s of pre-tension, the arm held, before the first reach
    for _ in range(25):
        w.step(5.0)
        assert w.env.physics.theta == 0.0
    assert not w.pretensed and w.k == 0
    thetas = []
    for _ in range(100):  # 0.4 s reach, 0.1 s rest, 0.1 s pre-tension, then the next episode
        w.step(5.0)
        thetas.append(w.env.physics.theta)
    assert w.episode == 0 and w.resting
    assert max(thetas) > 0.05  # the subject and u moved the arm
    for _ in range(25):
        w.step(5.0)
    assert w.episode == 1 and w.pretensed and w.env.physics.theta == 0.0
    for _ in range(25):
        raw = w.step(5.0)
    assert w.episode == 1 and not w.resting and not w.pretensed and w.k == 0
    assert w.env.physics.theta == 0.0 and raw.shape == (2,)


def _emg(rng, n, amp=0.1):
    return amp * rng.standard_normal((n, 2))


def test_pipeline_250hz_blocks_give_e_at_10hz_with_health():
    rng = np.random.default_rng(0)
    p = EmgPipeline(PipelineConfig(mvc=MvcConfig(e_max=(5.0, 5.0))))
    envs, t = [], 0.0
    for _ in range(100):  # 2 s of 5-sample blocks at 250 Hz
        t += 0.02
        envs += p.feed(_emg(rng, 5), 250.0, t, int(t * 1e9))
    assert len(envs) == 20  # one E per 25 samples
    assert all(e.health is EmgHealth.OK for e in envs[-10:])
    e = envs[-1]
    assert e.e[0] > 0 and e.mvc_pct[0] == pytest.approx(100 * e.e[0] / 5.0)
    stamps = np.diff([x.stamp_ns for x in envs]) / 1e9
    np.testing.assert_allclose(stamps, 0.1, atol=1e-6)
    # NaN: the health says so, no NaN escapes, the filters recover afterwards
    bad = _emg(rng, 5)
    bad[2, 1] = np.nan
    out = []
    for i in range(10):
        t += 0.02
        out += p.feed(bad if i == 0 else _emg(rng, 5), 250.0, t, int(t * 1e9))
    assert out[0].health is EmgHealth.NAN and all(math.isfinite(v) for x in out for v in (*x.e, *x.mvc_pct))
    for _ in range(40):
        t += 0.02
        out = p.feed(_emg(rng, 5), 250.0, t, int(t * 1e9)) or out
    assert out[-1].health is EmgHealth.OK and out[-1].e[1] > 0
    # flat line
    for _ in range(40):
        t += 0.02
        out = p.feed(np.full((5, 2), 0.01), 250.0, t, int(t * 1e9)) or out
    assert out[-1].health is EmgHealth.FLAT
    assert p.check(t + 1.0) is EmgHealth.DISCONNECTED


def test_pipeline_without_any_data_becomes_disconnected():
    """A source that never delivers (a device that does not open, blocks that never fit): UNKNOWN at
    first, DISCONNECTED after the start-up timeout, from the first time it was asked."""
    p = EmgPipeline(PipelineConfig())
    assert p.check(10.0) is EmgHealth.NO_DATA_YET
    assert p.check(10.9) is EmgHealth.NO_DATA_YET
    assert p.check(11.1) is EmgHealth.DISCONNECTED and not p.health.assist_allowed
    # blocks that do not fit the configuration (channel 1 of a one-channel source) count as none
    q = EmgPipeline(PipelineConfig(channels=(0, 1)))
    with pytest.raises(ValueError):
        q.feed(np.zeros((5, 1)), 250.0, 0.0, 0)
    assert q.check(1.5) is EmgHealth.DISCONNECTED


def test_pipeline_1khz_one_channel_and_mvc_calibration(tmp_path):
    rng = np.random.default_rng(1)
    f = tmp_path / "mvc.json"
    cfg = PipelineConfig(channels=(0, -1), mvc=MvcConfig(calibration_s=1.0, file=str(f), percentile=100.0))
    p = EmgPipeline(cfg)
    envs, t = [], 0.0
    for _ in range(150):  # 3 s at 1000 Hz, 20-sample blocks; the first second contracts harder
        t += 0.02
        amp = 0.4 if t < 1.0 else 0.1
        envs += p.feed(amp * rng.standard_normal((20, 1)), 1000.0, t, int(t * 1e9))
    assert 29 <= len(envs) <= 30  # E at 10 Hz after decimation to 250 Hz
    assert all(e.e[1] == 0.0 for e in envs)  # the absent channel reads 0 and is not judged
    assert envs[-1].health is EmgHealth.OK
    e_max = p.calibration.e_max
    assert f.exists() and e_max[0] > 2 * envs[-1].e[0]  # E_max from the harder first second
    assert envs[-1].mvc_pct[0] == pytest.approx(100 * envs[-1].e[0] / e_max[0])
    p2 = EmgPipeline(PipelineConfig(mvc=MvcConfig(file=str(f))))  # loaded at start
    np.testing.assert_allclose(p2.calibration.e_max, e_max)


def test_pipeline_calibrates_on_healthy_windows_only():
    """MVC windows count only while the health is OK: a saturated start (clipping at the configured
    rail) would otherwise set E_max from the clipped bursts."""
    rng = np.random.default_rng(2)
    p = EmgPipeline(
        PipelineConfig(channels=(0, -1), rail_mv=1.0, mvc=MvcConfig(calibration_s=1.6, percentile=100.0))
    )
    envs, t = [], 0.0
    for i in range(125):  # 2.5 s of 5-sample blocks at 250 Hz; the first 0.6 s clips at the rail
        t += 0.02
        x = np.clip(rng.normal(0, 3.0, (5, 1)), -1, 1) if i < 30 else rng.normal(0, 0.1, (5, 1))
        envs += [(t, e) for e in p.feed(x, 250.0, t, int(t * 1e9))]
    k = next(i for i, (tt, _) in enumerate(envs) if tt - envs[0][0] >= 1.6)  # the E that ends it
    during = [e for _, e in envs[: k + 1]]
    sat = [e.e[0] for e in during if e.health is EmgHealth.SATURATED]
    ok = [e.e[0] for e in during if e.health is EmgHealth.CALIBRATING]  # healthy, in the trial
    assert len(sat) >= 5 and len(ok) >= 3
    e_max = p.calibration.e_max
    assert e_max[0] == pytest.approx(max(ok)) and e_max[0] < 0.5 * max(sat)
    assert e_max[1] == 5.0  # the absent channel keeps its configured E_max


def test_pipeline_uses_the_configured_rail():
    """Noise reaching +-1 mV without piling up on one value: saturated against a configured 1 mV rail,
    which the rail-unknown check cannot tell; with a rail the source reports as well (its ADC's full
    scale), the lower of the two is judged: the front end clips first (before, the source's won and a
    front end clipping at 1 mV on a 10 mV ADC read OK)."""
    rng = np.random.default_rng(3)

    def health(cfg, rail_mv=None):
        p, t = EmgPipeline(cfg), 0.0
        for _ in range(50):
            t += 0.02
            p.feed(rng.normal(0, 1.0, (5, 2)), 250.0, t, int(t * 1e9), rail_mv)
        return p.health

    assert health(PipelineConfig()) is EmgHealth.OK
    assert health(PipelineConfig(rail_mv=1.0)) is EmgHealth.SATURATED
    assert health(PipelineConfig(rail_mv=1.0), rail_mv=10.0) is EmgHealth.SATURATED
    assert health(PipelineConfig(rail_mv=10.0), rail_mv=1.0) is EmgHealth.SATURATED
    assert health(PipelineConfig(), rail_mv=10.0) is EmgHealth.OK


def test_pipeline_stamps_each_e_at_its_window_end_inside_a_block():
    """Blocks of 7 samples at 250 Hz end off the 25-sample E windows: each E carries the stamp of its
    window's last sample, not that of the block that completed it."""
    rng = np.random.default_rng(4)
    p = EmgPipeline()
    t0_ns, dt_ns = 10**18, 4_000_000  # sample k at t0 + k * 4 ms
    envs, n = [], 0
    for _ in range(60):
        n += 7
        envs += p.feed(_emg(rng, 7), 250.0, n * 0.004, t0_ns + (n - 1) * dt_ns)  # the block's last sample
    assert len(envs) == 60 * 7 // 25
    want = [t0_ns + (25 * j + 24) * dt_ns for j in range(len(envs))]
    np.testing.assert_allclose([e.stamp_ns for e in envs], want, rtol=0, atol=1)


def test_transition_buffer_drops_resets_and_bad_values():
    b = TransitionBuffer()
    assert b.add([0.1, 1.0, 1.5, 1.5], [5.0], [0.2, 1.0, 1.4, 1.5])
    assert not b.add([1.57, 0.0, 1.0, 1.0], [5.0], [0.0, 0.0, 1.5, 1.5])  # the reset back to 0
    assert not b.add([0.1, np.nan, 1.5, 1.5], [5.0], [0.2, 1.0, 1.4, 1.5])
    assert not b.add([0.1, 1.0, 1.5], [5.0], [0.2, 1.0, 1.4, 1.5])
    assert not b.add([0.1, 1.0, 1e3, 1.5], [5.0], [0.2, 1.0, 1.4, 1.5])
    x, u, x1 = b.arrays()
    assert x.shape == (1, 4) and u.shape == (1, 1) and x1.shape == (1, 4)
    assert b.rejected == {"not_a_step": 1, "non_finite": 1, "shape": 1, "out_of_range": 1}


def test_transition_buffer_kinematic_check_is_the_trapezoid():
    """theta' - theta against dt (thd + thd') / 2, both ways: fast consistent steps are kept, steps
    that a plain dt thd, or the sum instead of the difference, would take for consistent are not."""
    b = TransitionBuffer()
    assert b.add([0.0, 5.0, 1.5, 1.5], [5.0], [0.8, 11.0, 1.5, 1.5])  # accelerating: dt thd says 0.5
    assert b.add([1.0, -6.0, 1.5, 1.5], [-5.0], [0.3, -8.0, 1.5, 1.5])  # backwards
    assert not b.add([0.0, 5.0, 1.5, 1.5], [5.0], [-0.5, 5.0, 1.5, 1.5])  # moved against its velocity
    assert not b.add([0.0, 5.0, 1.5, 1.5], [5.0], [0.5, -5.0, 1.5, 1.5])  # dt thd = 0.5: consistent alone
    assert len(b) == 2 and b.rejected == {"not_a_step": 2}


def test_transition_buffer_checks_the_next_state_and_the_torque_and_drops_the_oldest():
    b = TransitionBuffer(BufferConfig(capacity=3))
    step = ([0.1, 1.0, 1.5, 1.5], [0.2, 1.0, 1.5, 1.5])  # a consistent step
    assert not b.add(step[0], [5.0], [0.2, 1.0, 1e3, 1.5])  # E' out of range
    assert not b.add(step[0], [5.0], [0.2, 1.0, 1.5, -60.0])
    assert not b.add(step[0], [np.nan], step[1])
    assert not b.add(step[0], [np.inf], step[1])
    assert len(b) == 0 and b.rejected == {"out_of_range": 2, "non_finite": 2}
    for i in range(5):  # full at 3: the oldest goes
        assert b.add([0.1 * i, 0.0, 1.5, 1.5], [float(i)], [0.1 * i, 0.0, 1.5, 1.5])
    x, u, x1 = b.arrays()
    assert u[:, 0].tolist() == [2.0, 3.0, 4.0] and len(b) == 3 and b.total == 5
    np.testing.assert_allclose(x[:, 0], [0.2, 0.3, 0.4])
    np.testing.assert_allclose(x1[:, 0], [0.2, 0.3, 0.4])


# -- the assist policy package and its checks ---------------------------------------------------------


def _rbf_tensors(seed=0, n=5, scale=1.0):
    g = torch.Generator().manual_seed(seed)
    d = torch.float64
    return {
        "kind_rbf": torch.ones(1),
        "centres": torch.randn(n, 4, generator=g, dtype=d),
        "targets": scale * torch.randn(n, 1, generator=g, dtype=d),
        "log_ls": torch.zeros(1, 4, dtype=d),
        "u_max": torch.tensor([10.0], dtype=d),
        "sn2": torch.tensor([1e-4], dtype=d),
        "spec_state_dim": torch.tensor([4]),
        "spec_angle_idx": torch.zeros(0, dtype=torch.int64),
        "spec_policy_idx": torch.tensor([0, 1, 2, 3]),
    }


def _pkg(version, **kw):
    t = _rbf_tensors(**kw)
    return wlib.pack(
        assist_policy.MODEL, assist_policy.architecture_of(t), t, version, {"predicted_cost": 1.0}
    )


def test_policy_package_shapes_are_checked():
    t = _rbf_tensors()
    arch = assist_policy.architecture_of(t)
    assert arch == {"kind": "rbf", "n_basis": 5, "n_in": 4, "n_out": 1, "state_dim": 4, "angle_idx": [],
                    "policy_idx": [0, 1, 2, 3]}  # fmt: skip
    pkg = wlib.pack(assist_policy.MODEL, {**arch, "n_basis": 6}, t, 1)
    with pytest.raises(wlib.WeightsRejected) as e:
        wlib.verify(pkg, assist_policy.build, expected_model=assist_policy.MODEL)
    assert e.value.reason == "shape"


def test_policy_store_checks_swaps_and_persists(tmp_path):
    from hilo.assist.policy_store import PolicyStore, PolicyStoreConfig

    store = PolicyStore(PolicyStoreConfig(directory=str(tmp_path)))
    ok, _ = store.offer(_pkg(1))
    assert ok and store.version == 1 and isinstance(store.controller, StateController)  # PILCO's own
    x = np.array([0.3, 0.5, 1.5, 1.0])
    u1 = store.controller.act(x)
    assert math.isfinite(u1) and abs(u1) <= 10.0
    bad = _pkg(2, seed=1)
    bad.sha256 = "0" * 64  # corrupted in transit
    ok, why = store.offer(bad)
    assert not ok and "sha256" in why and store.version == 1 and store.controller.act(x) == u1
    t = _rbf_tensors(seed=2)
    t["targets"][0, 0] = float("nan")
    nan = wlib.pack(assist_policy.MODEL, assist_policy.architecture_of(t), t, 3)
    assert not store.offer(nan)[0] and store.version == 1
    assert not store.offer(_pkg(1, seed=3))[0]  # not newer
    assert store.offer(store.package) == (False, "already in use or rejected before")  # republished: no-op
    rejected = store.rejected
    assert not store.offer(bad)[0] and store.rejected == rejected  # a known bad one is ignored quietly
    ok, _ = store.offer(_pkg(4, seed=4))
    assert ok and store.version == 4 and store.controller.act(x) != u1
    # the last good one comes back at start
    again = PolicyStore(PolicyStoreConfig(directory=str(tmp_path)))
    assert again.load_last_good() and again.version == 4
    assert again.controller.act(x) == pytest.approx(store.controller.act(x))


def _linear_pkg(version, u_nm, u_max=10.0):
    """u = u_max sin(0 . x + b): the same torque u_nm on every state."""
    d = torch.float64
    t = {
        "kind_linear": torch.ones(1),
        "weight": torch.zeros(1, 4, dtype=d),
        "bias": torch.tensor([math.asin(u_nm / u_max)], dtype=d),
        "u_max": torch.tensor([u_max], dtype=d),
        "spec_state_dim": torch.tensor([4]),
        "spec_angle_idx": torch.zeros(0, dtype=torch.int64),
        "spec_policy_idx": torch.tensor([0, 1, 2, 3]),
    }
    return wlib.pack(assist_policy.MODEL, assist_policy.architecture_of(t), t, version)


def test_policy_store_refuses_a_probe_torque_beyond_u_max():
    """A policy whose own bound is wider than the joint's (20 N m against 10) answers the probe
    state with 15 N m, or -15: refused, though finite and well formed."""
    from hilo.assist.policy_store import PolicyStore, PolicyStoreConfig

    store = PolicyStore(PolicyStoreConfig(directory=""), u_max_nm=10.0)
    for version, u in ((1, 15.0), (2, -15.0)):
        ok, why = store.offer(_linear_pkg(version, u, u_max=20.0))
        assert not ok and "probe torque" in why and "outside +-10.0 N m" in why, why
    assert store.version == -1 and store.controller is None and store.rejected == 2
    ok, why = store.offer(_linear_pkg(3, 9.5, u_max=20.0))  # the same policy within the joint's bound
    assert ok and isinstance(store.controller, StateController), why
    assert store.controller.act(np.zeros(4)) == pytest.approx(9.5)


def test_a_policy_store_with_trusted_keys_refuses_unsigned_and_foreign_policies():
    """With trusted_keys configured, only a policy signed by the learner's key may reach the user's
    joint: an unsigned one (anyone on the bus) and one signed by another key under the learner's name
    are refused, and the current policy stays; the one signed by the trusted key is installed."""
    from hilo.assist.policy_store import PolicyStore, PolicyStoreConfig

    priv, pub = wlib.generate_key()
    other, _ = wlib.generate_key()
    store = PolicyStore(PolicyStoreConfig(directory="", trusted_keys={"learner": pub.hex()}))
    ok, why = store.offer(_linear_pkg(1, 2.5))  # unsigned
    assert not ok and "(signature)" in why and "not trusted" in why, why
    ok, why = store.offer(wlib.sign(_linear_pkg(2, 2.5), other, "learner"))  # another key
    assert not ok and "bad signature from 'learner'" in why, why
    assert store.version == -1 and store.controller is None and store.rejected == 2
    ok, why = store.offer(wlib.sign(_linear_pkg(3, 2.5), priv, "learner"))
    assert ok and store.version == 3, why
    assert store.controller.act(np.zeros(4)) == pytest.approx(2.5)


# -- the assist service's control step, without a bus ------------------------------------------------


@pytest.fixture
def assist(monkeypatch):
    """make(**config) -> (Assist started on a fake bus, clock): the service's monotonic clock is
    clock["t"]. Exploration without spread (explore_sd_nm 0): u is the mean, clamped."""
    from types import SimpleNamespace

    from hilo.assist import service as svc_mod
    from hilo.assist.policy_store import PolicyStoreConfig

    clock = {"t": 100.0}
    monkeypatch.setattr(svc_mod, "time", SimpleNamespace(monotonic=lambda: clock["t"]))

    def make(**kw):
        cfg = svc_mod.AssistConfig(policy=PolicyStoreConfig(directory=""), explore_sd_nm=0.0, **kw)
        a = svc_mod.Assist(cfg, StandInBus("assist"))
        a.start()
        return a, clock

    return make


def _at(a, clock, t, joint=None, e=(1.5, 1.5), armed=True, stamp_s=None):
    """At time t: the joint state (theta, theta_dot) if given, then an OK envelope (one control step)
    stamped at its source at stamp_s (default t)."""
    from hilo.core import keys
    from hilo.core import messages as m

    clock["t"] = 100.0 + t
    if joint is not None:
        a.on_joint(m.JointState(theta=joint[0], theta_dot=joint[1], armed=armed), a.key(keys.JOINT))
    env = m.EmgEnvelope(e_r=e[0], e_l=e[1], health=m.joint_pb2.EMG_HEALTH_OK)
    env.header.source_stamp_ns = int(1e9 * (1000.0 + (t if stamp_s is None else stamp_s)))
    a.on_envelope(env, a.key(keys.EMG_ENVELOPE))


def _sent(a, topic):
    from hilo.core import keys

    return a.bus.pubs[a.key(getattr(keys, topic))].sent


def test_nothing_assists_during_the_mvc_trial(assist, monkeypatch):
    """hilo emg with calibration_s > 0: the first 3 s are the MVC trial, the subject contracting as
    hard as they can. Its envelopes say EMG_HEALTH_CALIBRATING (and the service's health is degraded),
    so hilo assist commands no torque and explores none of its random torques on top of the effort,
    and no transition reaches the learner; once E_max is measured the envelopes are OK and assist
    starts. (They were OK throughout: assist explored at N(5, 3^2) N m during the trial.)"""
    from types import SimpleNamespace

    from hilo.core import keys
    from hilo.core import messages as m
    from hilo.emg import service as esvc
    from hilo.emg.pipeline import MvcConfig, PipelineConfig

    a, clock = assist()
    monkeypatch.setattr(esvc, "time", SimpleNamespace(monotonic=lambda: clock["t"]))
    emg = esvc.EmgService(
        esvc.EmgServiceConfig(pipeline=PipelineConfig(mvc=MvcConfig(calibration_s=3.0))), StandInBus("emg")
    )
    emg.start()
    rng = np.random.default_rng(0)
    seen, states = [], []
    for k in range(250):  # 5 s of 20 ms blocks at 1000 Hz, the first 3 s a maximal contraction
        t = 0.02 * (k + 1)
        clock["t"] = 100.0 + t
        blk = m.EmgRawBlock(sample_rate_hz=1000.0, channels=["0", "1"])
        blk.samples.extend(((0.2 if t < 3.0 else 0.03) * rng.standard_normal(40)).tolist())
        blk.header.source_stamp_ns = int(1e9 * (1000.0 + t))
        n = len(emg.bus.sent(keys.EMG_ENVELOPE))
        emg.on_raw_block(blk, keys.EMG_RAW)
        a.on_joint(m.JointState(theta=0.1, theta_dot=0.0, armed=True), a.key(keys.JOINT))
        for env in emg.bus.sent(keys.EMG_ENVELOPE)[n:]:
            a.on_envelope(env, a.key(keys.EMG_ENVELOPE))
            seen.append((t, env.health, _sent(a, "TORQUE")[-1].torque, len(_sent(a, "TRANSITIONS"))))
        states.append((t, emg.health_state()[0]))
    trial = [x for x in seen if x[0] < 2.9]
    after = [x for x in seen if x[0] > 3.2]
    assert len(trial) >= 20 and {h for _, h, _, _ in trial} <= {
        m.joint_pb2.EMG_HEALTH_CALIBRATING,
        m.joint_pb2.EMG_HEALTH_UNKNOWN,  # the monitor's first window
    }
    assert m.joint_pb2.EMG_HEALTH_CALIBRATING in {h for _, h, _, _ in trial}
    assert all(u == 0.0 for _, _, u, _ in trial) and trial[-1][3] == 0
    assert {st for t, st in states if 0.6 < t < 2.9} == {m.health_pb2.SERVICE_STATE_DEGRADED}
    assert emg.pipeline.calibrated and not emg.pipeline.calibrating
    assert {h for _, h, _, _ in after} == {m.joint_pb2.EMG_HEALTH_OK}
    assert after[-1][2] == 5.0 and after[-1][3] > 0  # exploring now, and learning from it


def test_assist_zeroes_the_torque_on_a_stale_joint_state(assist):
    a, clock = assist()
    _at(a, clock, 0.0, joint=(0.3, 0.1))
    _at(a, clock, 0.09)  # the joint state 0.09 s old: fresh (joint_stale_s 0.1)
    assert [x.torque for x in _sent(a, "TORQUE")] == [5.0, 5.0] and a.mode == "explore"
    _at(a, clock, 0.2)  # 0.2 s old: stale
    assert _sent(a, "TORQUE")[-1].torque == 0.0 and a.mode == "fallback_state"
    assert len(_sent(a, "TRANSITIONS")) == 1  # only the one between the two fresh states
    _at(a, clock, 0.3, joint=(0.32, 0.1))
    assert _sent(a, "TORQUE")[-1].torque == 5.0 and a.mode == "explore"


@pytest.mark.parametrize("mean", [50.0, -50.0])
def test_assist_clamps_the_torque_to_u_max(assist, mean):
    a, clock = assist(explore_mean_nm=mean)
    _at(a, clock, 0.0, joint=(0.3, 0.1))
    _at(a, clock, 0.1, joint=(0.31, 0.1))
    assert [x.torque for x in _sent(a, "TORQUE")] == [math.copysign(10.0, mean)] * 2
    (t,) = _sent(a, "TRANSITIONS")
    assert list(t.action) == [math.copysign(10.0, mean)]  # the learner sees the torque applied


def test_assist_publishes_no_transition_across_a_gap(assist):
    """Envelopes 0.2 s apart (one lost): more than max_step_s (0.15 s), less than envelope_stale_s
    (0.25 s, after which the tick would forget the previous step), so only the gap check stands."""
    a, clock = assist()
    _at(a, clock, 0.0, joint=(0.3, 0.1))
    _at(a, clock, 0.2, joint=(0.32, 0.1))
    assert len(_sent(a, "TORQUE")) == 2 and _sent(a, "TRANSITIONS") == []
    _at(a, clock, 0.3, joint=(0.33, 0.1), e=(1.4, 1.3))
    (t,) = _sent(a, "TRANSITIONS")
    assert list(t.action) == [5.0]  # the states travel as float32
    assert list(t.robot_state) == pytest.approx([0.32, 0.1, 1.5, 1.5], rel=1e-6)
    assert list(t.next_state) == pytest.approx([0.33, 0.1, 1.4, 1.3], rel=1e-6)


def test_assist_explores_for_the_papers_15_s_then_gives_zero_torque_until_a_policy_comes(assist):
    """A learner that never delivers (dead, its fits failing) must not leave the user under random
    torques: 150 exploration steps (15 s at 10 Hz), then zero torque and health DEGRADED, saying why;
    the transitions go on (zero torque is data too)."""
    from hilo.core import messages as m

    a, clock = assist(explore_max_steps=3)
    for k in range(6):
        _at(a, clock, 0.1 * k, joint=(0.3 + 0.01 * k, 0.1))
    assert [x.torque for x in _sent(a, "TORQUE")] == [5.0] * 3 + [0.0] * 3
    assert a.mode == "explored" and a.explore_steps == 3 and len(_sent(a, "TRANSITIONS")) == 5
    state, text = a.health_state()
    assert state == m.health_pb2.SERVICE_STATE_DEGRADED and "exploration over after 3 steps" in text


@pytest.mark.parametrize("e", [(60.0, 1.0), (1.0, -0.5), (float("nan"), 1.0), (1.0, float("inf"))])
def test_assist_gives_zero_torque_for_an_envelope_no_muscle_makes(assist, e):
    """E beyond the learner's bound (50, 10 x MVC), negative or non-finite, whatever its health says:
    zero torque and no transition, as for an EMG fault."""
    a, clock = assist()
    _at(a, clock, 0.0, joint=(0.3, 0.1))
    _at(a, clock, 0.1, joint=(0.31, 0.1), e=e)
    assert _sent(a, "TORQUE")[-1].torque == 0.0 and a.mode == "fallback_emg"
    assert _sent(a, "TRANSITIONS") == []


def test_an_electrode_pop_reads_artefact_and_never_reaches_the_envelope():
    """A subject at rest, then one 5 ms pop of 30 mV (below the serial ADC's 32.767 mV full scale):
    before, the next envelopes read E = 77, 12, 7 (15 x E_max down), all health OK. Now the block never
    reaches the filters and the health reads ARTEFACT for artefact_hold_s, then OK again."""
    rng = np.random.default_rng(5)
    p, t, envs = EmgPipeline(PipelineConfig()), 0.0, []
    for k in range(150):  # 3 s of 20 ms blocks at 1000 Hz
        t += 0.02
        x = rng.normal(0, 0.008, (20, 2))
        if k == 100:
            x[5:10, 0] = 30.0
        envs += [(t, e) for e in p.feed(x, 1000.0, t, int(t * 1e9), rail_mv=32.767)]
    rest = [e.e[0] for tt, e in envs if 1.0 < tt < 2.0]
    after = [(tt, e) for tt, e in envs if tt >= 2.02]
    assert max(e.e[0] for _, e in after) < 2 * max(rest)  # no trace of the pop in E
    art = [tt for tt, e in after if e.health is EmgHealth.ARTEFACT]
    assert art and art[0] <= 2.1 + 1e-6 and 0.45 <= art[-1] - 2.02 <= 0.55  # the next E, for 0.5 s
    assert all(e.health is EmgHealth.OK for tt, e in after if tt > art[-1] + 0.01)
    assert p.artefact_blocks == 1


def test_a_huge_envelope_against_a_measured_mvc_reads_artefact():
    """With E_max measured (a calibration file), an envelope beyond artefact_e_factor x E_max is no
    contraction; with the configured default E_max (another subject's), none is judged so."""
    import json
    import tempfile
    from pathlib import Path

    rng = np.random.default_rng(6)
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "mvc.json"
        f.write_text(json.dumps({"e_max": [0.5, 0.5]}))

        def run(mvc):
            p, t, out = EmgPipeline(PipelineConfig(mvc=mvc)), 0.0, []
            for _ in range(50):
                t += 0.02
                out += p.feed(rng.normal(0, 0.2, (5, 2)), 250.0, t, int(t * 1e9))  # E ~ 4
            return {e.health for e in out[-5:]}

        assert run(MvcConfig(file=str(f))) == {EmgHealth.ARTEFACT}
        assert run(MvcConfig()) == {EmgHealth.OK}
    with pytest.raises(ValueError, match="e_max"):
        EmgPipeline(PipelineConfig(mvc=MvcConfig(e_max=(0.0, 5.0))))


def test_joint_manifest_and_configs_load():
    from hilo.assist.service import AssistConfig
    from hilo.core import config as configlib
    from hilo.drive.service import DriveServiceConfig
    from hilo.emg.service import EmgServiceConfig
    from hilo.learner.service import LearnerConfig
    from hilo.sim.joint import SimJointConfig
    from hilo.tools.launch import load_manifest

    man = load_manifest("deploy/joint.toml")
    names = [s.name for s in man.service]
    assert names == ["can", "sim", "drive", "emg", "assist", "learner"]
    types = {"sim": SimJointConfig, "drive": DriveServiceConfig, "emg": EmgServiceConfig,
             "assist": AssistConfig, "learner": LearnerConfig}  # fmt: skip
    for s in man.service:
        if s.name == "can":
            continue
        cfg = configlib.load(types[s.name], s.command[s.command.index("--config") + 1])
        assert cfg.robot == "arm1"
    drive = configlib.load(DriveServiceConfig, "deploy/joint/drive.toml")
    sim = configlib.load(SimJointConfig, "deploy/joint/sim.toml")
    assert drive.kind == "joint" and drive.joint_node == sim.joint_node and drive.can.port == sim.can.port
    assert drive.joint.limits.stale_after_s > 0.1  # assist commands every 0.1 s


def test_assist_commands_nothing_and_learns_nothing_while_drive_is_not_armed(assist):
    """drive waiting, refused or halted still publishes the joint's angle: no torque is commanded, and no
    transition tells the learner of a torque that never acted."""
    a, clock = assist()
    for k in range(4):
        _at(a, clock, 0.1 * k, joint=(0.3, 0.1), armed=False)
    assert [x.torque for x in _sent(a, "TORQUE")] == [0.0] * 4 and a.mode == "fallback_unarmed"
    assert _sent(a, "TRANSITIONS") == [] and a.health_state()[0] == m_health().SERVICE_STATE_DEGRADED
    _at(a, clock, 0.4, joint=(0.3, 0.1))
    _at(a, clock, 0.5, joint=(0.31, 0.1))
    assert _sent(a, "TORQUE")[-1].torque == 5.0 and len(_sent(a, "TRANSITIONS")) == 1


def test_assist_publishes_no_transition_between_envelopes_delivered_in_a_burst(assist):
    """A backlog of envelopes, stamped 0.1 s apart at the source but delivered 1 ms apart: each torque
    acted for a moment, so none of them makes a transition; the next on-time step does."""
    a, clock = assist()
    _at(a, clock, 0.0, joint=(0.5, 1.2))
    for k in range(1, 5):
        _at(a, clock, 0.001 * k, joint=(0.5, 1.2), stamp_s=0.1 * k)  # stamps 0.1 s apart, delivered at once
    assert len(_sent(a, "TORQUE")) == 5 and _sent(a, "TRANSITIONS") == []
    _at(a, clock, 0.104, joint=(0.55, 1.2), stamp_s=0.5)
    assert len(_sent(a, "TRANSITIONS")) == 1
    # and the other way round: on time here, but one burst at the source
    a2, clock2 = assist()
    _at(a2, clock2, 0.0, joint=(0.5, 1.2))
    for k in range(1, 5):
        _at(a2, clock2, 0.1 * k, joint=(0.5, 1.2), stamp_s=0.001 * k)  # one source burst, spread out
    assert _sent(a2, "TRANSITIONS") == []
    _at(a2, clock2, 0.5, joint=(0.55, 1.2), stamp_s=0.104)
    assert len(_sent(a2, "TRANSITIONS")) == 1


def m_health():
    from hilo.core import messages as m

    return m.health_pb2


def test_pipeline_refuses_a_rate_it_cannot_process_on_every_block_not_just_the_first():
    """A source that falls below 250 Hz: refused, and refused again on its next block (it used to be
    processed from then on as if it still came at the old rate, its envelopes healthy)."""
    rng = np.random.default_rng(5)
    p, t = EmgPipeline(PipelineConfig()), 0.0
    for _ in range(50):
        t += 0.02
        p.feed(rng.standard_normal((20, 2)), 1000.0, t, int(t * 1e9))
    for _ in range(5):
        t += 0.1
        with pytest.raises(ValueError, match="below"):
            p.feed(rng.standard_normal((10, 2)), 100.0, t, int(t * 1e9))
    assert p.check(t + 0.6) is EmgHealth.DISCONNECTED


def test_pipeline_back_after_a_disconnect_judges_and_sums_fresh_samples_only():
    """Data back after a disconnect: not OK before a full window of new samples, and no envelope
    that mixes samples from before the gap with new ones."""
    rng = np.random.default_rng(6)
    p, t, envs = EmgPipeline(PipelineConfig(mvc=MvcConfig(e_max=(5.0, 5.0)))), 0.0, []
    for _ in range(51):  # 1.02 s: 255 samples, 5 into the next window
        t += 0.02
        envs += p.feed(_emg(rng, 5), 250.0, t, int(t * 1e9))
    assert envs[-1].health is EmgHealth.OK
    t += 10.0
    assert p.check(t) is EmgHealth.DISCONNECTED
    per_block = []
    for _ in range(5):  # 25 new samples: one window of them
        t += 0.02
        per_block.append(len(p.feed(_emg(rng, 5), 250.0, t, int(t * 1e9))))
    assert p.health is EmgHealth.NO_DATA_YET  # 0.1 s of data, not yet a full health window
    assert per_block == [0, 0, 0, 0, 1]  # 5 old + 20 new samples would have closed a window at the 4th


def test_a_bad_calibration_file_keeps_the_configured_e_max(tmp_path):
    for text in ('{"e_max": [5.0', '{"e_max": [5.0, 0.0]}', '{"x": 1}', "[]"):
        f = tmp_path / "mvc.json"
        f.write_text(text)
        p = EmgPipeline(PipelineConfig(mvc=MvcConfig(file=str(f), e_max=(4.0, 4.0))))
        np.testing.assert_allclose(p.calibration.e_max, [4.0, 4.0])


def test_the_learner_publishes_no_policy_with_a_non_finite_metric(tmp_path):
    """A search whose first evaluation failed leaves its initial cost NaN: every subscriber's bus would
    drop that ModelWeights as non-finite while the learner kept it as its last good policy."""
    from types import SimpleNamespace

    from hilo.learner.service import Learner, LearnerConfig

    svc = Learner(LearnerConfig(directory=str(tmp_path)), StandInBus("learner"))
    svc.start()
    tensors = {"x": np.zeros(1)}
    svc.trainer = SimpleNamespace(
        train=lambda *a: SimpleNamespace(
            tensors=tensors,
            metrics={"initial_cost": float("nan")},
            initial_cost=float("nan"),
            predicted_cost=1.0,
        )  # fmt: skip
    )
    svc._iterate((np.zeros((3, 4)), np.zeros((3, 1)), np.zeros((3, 4))))
    assert svc.failures == 1 and svc.package is None and "non-finite" in svc.last_error
    assert not list(tmp_path.iterdir())


def _linear_policy_tensors(weight: torch.Tensor) -> dict:
    """The tensors of a linear PILCO policy on the 4-D state, with this weight."""
    return {
        "kind_linear": torch.ones(1),
        "weight": weight,
        "bias": torch.zeros(1, dtype=torch.float64),
        "spec_state_dim": torch.tensor([4]),
        "spec_angle_idx": torch.tensor([0]),
        "spec_policy_idx": torch.tensor([0, 1, 2, 3]),
    }


def _trainer_returning(tensors: dict):
    """A stand-in trainer whose every iteration gives these tensors, with finite metrics."""
    from types import SimpleNamespace

    return SimpleNamespace(
        train=lambda *a: SimpleNamespace(
            tensors=tensors, metrics={"initial_cost": 2.0}, initial_cost=2.0, predicted_cost=1.0
        )
    )


def test_the_next_iteration_waits_for_an_episode_of_the_policy_just_out(tmp_path):
    """An iteration takes ~20 s while the joint goes on at 10 Hz. The next one waits for
    transitions_per_iteration transitions after the policy is out, so that it learns from that policy
    acting; counted from when training started, the ~200 transitions of the previous policy that came
    in meanwhile made it due at once (its data held none of the new policy's)."""
    import threading

    from hilo.core import keys
    from hilo.core import messages as m
    from hilo.learner.service import Learner, LearnerConfig

    cfg = LearnerConfig(directory=str(tmp_path), initial_transitions=20, transitions_per_iteration=10)
    svc = Learner(cfg, StandInBus("learner"))
    svc.start()
    release, sizes = threading.Event(), []
    tensors = _linear_policy_tensors(torch.zeros((1, 4), dtype=torch.float64))

    def train(*data):
        sizes.append(svc.buffer.total)
        assert release.wait(5.0)
        return _trainer_returning(tensors).train(*data)

    svc.trainer = type("T", (), {"train": staticmethod(train)})()
    key, stamp = svc.key(keys.TRANSITIONS), [0]

    def feed(n):
        for _ in range(n):
            stamp[0] += 1
            t = m.Transition(robot="arm1", robot_state=[0.1, 0.0, 1.0, 1.0], action=[1.0])
            t.next_state.extend([0.1, 0.0, 1.0, 1.0])
            t.header.source_stamp_ns = stamp[0]
            svc.on_transition(t, key)
            svc.tick(0.0)

    feed(20)  # the initial transitions: the first iteration starts
    feed(50)  # while it trains
    release.set()
    svc._worker.join(5.0)
    assert svc.iterations == 1 and sizes == [20]
    release.clear()
    feed(9)
    assert not svc._worker.is_alive() and len(sizes) == 1  # not due: 9 of the new policy's 10
    feed(1)
    assert len(sizes) == 2 and sizes[1] == 80  # due after 10 more, not at once
    release.set()
    svc._worker.join(5.0)


def test_a_restarted_learner_warm_starts_its_search_from_the_saved_policy(tmp_path, monkeypatch):
    """The learner restarted mid-session (the launcher restarts it on failure) goes on from the policy
    the joint runs: the saved package's tensors are its trainer's warm start (its search started from a
    random policy, and the next policy could undo the session's learning). The agent takes a policy of
    its own layout and refuses another."""
    from hilo.learner import trainer as trainer_mod
    from hilo.learner.service import Learner, LearnerConfig
    from hilo.models import assist_policy
    from hilo.models import weights as wlib

    t1 = trainer_mod.AssistTrainer()
    t1.agent._init_policy()
    tensors = t1.agent.policy_tensors()
    t2 = trainer_mod.AssistTrainer()
    t2.warm_start(tensors)
    got = t2.agent.policy_tensors()
    assert set(got) == set(tensors) and all(torch.equal(got[k], tensors[k]) for k in tensors)
    other = dict(tensors, spec_policy_idx=torch.tensor([0, 1]))
    with pytest.raises(ValueError):
        t2.warm_start(other)

    pkg = wlib.pack(assist_policy.MODEL, assist_policy.architecture_of(tensors), tensors, version=4)
    wlib.save(pkg, tmp_path, assist_policy.MODEL)
    warm = []

    class Recording:
        def __init__(self, cfg):
            pass

        def warm_start(self, t):
            warm.append(t)

        def train(self, *data):
            return _trainer_returning(tensors).train(*data)

    monkeypatch.setattr(trainer_mod, "AssistTrainer", Recording)
    svc = Learner(LearnerConfig(directory=str(tmp_path)), StandInBus("learner"))
    svc.start()
    svc._iterate((np.zeros((3, 4)), np.zeros((3, 1)), np.zeros((3, 4))))
    assert len(warm) == 1 and all(torch.equal(warm[0][k], tensors[k]) for k in tensors)
    assert svc.version == 5


def test_a_failed_policy_save_leaves_the_last_pair_whole(tmp_path, monkeypatch):
    """A full disk while the header is written: the saved pair is the old one, loadable (the bytes were
    replaced first and the old header then named another sha256: a pair every loader refused)."""
    from pathlib import Path

    from hilo.models import weights as wlib

    old = wlib.pack("assist_policy", {"a": 1}, {"w": torch.zeros(2)}, version=1)
    wlib.save(old, tmp_path, "assist_policy")
    new = wlib.pack("assist_policy", {"a": 1}, {"w": torch.ones(2)}, version=2)
    real = Path.write_text

    def full(self, *a, **kw):
        if self.name.endswith(".json.tmp"):
            raise OSError(28, "No space left on device")
        return real(self, *a, **kw)

    monkeypatch.setattr(Path, "write_text", full)
    with pytest.raises(OSError):
        wlib.save(new, tmp_path, "assist_policy")
    monkeypatch.undo()
    back = wlib.load(tmp_path, "assist_policy")
    wlib.check_sha256(back)
    assert back.version == 1 and not list(tmp_path.glob("*.tmp"))


def test_assist_does_not_explore_when_its_saved_policy_is_unusable(assist, tmp_path):
    """A policy was learned for this joint, and its saved copy is torn: assist starts at zero torque,
    waiting for the learner, not with the first session's random torques (up to 10 N m), and takes the
    learner's next policy when it comes."""
    from hilo.assist.policy_store import PolicyStoreConfig
    from hilo.models import assist_policy
    from hilo.models import weights as wlib

    wlib.save(_linear_pkg(3, 1.0), tmp_path, assist_policy.MODEL)
    (tmp_path / "assist_policy.safetensors").write_bytes(b"torn")
    a, clock = assist()
    a.store = a.store.__class__(PolicyStoreConfig(directory=str(tmp_path)))
    a.start()
    _at(a, clock, 0.0, joint=(0.3, 0.1))
    _at(a, clock, 0.1, joint=(0.3, 0.1))
    assert a.mode == "wait_saved_unusable" and [x.torque for x in _sent(a, "TORQUE")] == [0.0, 0.0]
    assert a.explore_steps == 0 and "saved policy unusable" in a.health_state()[1]
    ok, why = a.store.offer(_linear_pkg(4, 1.0))
    assert ok, why
    _at(a, clock, 0.2, joint=(0.3, 0.1))
    assert a.mode == "policy" and _sent(a, "TORQUE")[-1].torque == pytest.approx(1.0)


def test_the_learner_keeps_out_other_robots_duplicates_non_finite_policies_and_torn_saves(tmp_path):
    """Transitions labelled for another robot, or the same step twice (equal stamps pass the bus), went
    into the training buffer; a policy with NaN tensors and finite metrics was published and saved over
    the last good one; a save torn between its two files was republished at every start."""

    from hilo.core import keys
    from hilo.core import messages as m
    from hilo.learner.service import Learner, LearnerConfig
    from hilo.models import weights as wlib

    svc = Learner(LearnerConfig(directory=str(tmp_path)), StandInBus("learner"))
    svc.start()
    key = svc.key(keys.TRANSITIONS)
    for robot, stamp in (("arm2", 10), ("arm1", 11), ("arm1", 11), ("arm1", 12)):
        t = m.Transition(robot=robot, robot_state=[0.1, 0.0, 1.0, 1.0], action=[1.0])
        t.next_state.extend([0.12, 0.1, 0.9, 1.0])
        t.header.source_stamp_ns = stamp
        svc.on_transition(t, key)
    assert svc.buffer.total == 2
    assert svc.counters.dropped["wrong_robot"] == 1 and svc.counters.dropped["duplicate_transition"] == 1
    tensors = _linear_policy_tensors(torch.full((1, 4), float("nan"), dtype=torch.float64))
    svc.trainer = _trainer_returning(tensors)
    svc._iterate((np.zeros((3, 4)), np.zeros((3, 1)), np.zeros((3, 4))))
    assert (
        svc.failures == 1 and svc.package is None and "non-finite policy tensors ['weight']" in svc.last_error
    )
    assert not list(tmp_path.iterdir())
    tensors["weight"] = torch.zeros(1, 4, dtype=torch.float64)
    svc._iterate((np.zeros((3, 4)), np.zeros((3, 1)), np.zeros((3, 4))))
    assert svc.package is not None and svc.package.version == 1
    st = tmp_path / "assist_policy.safetensors"
    st.write_bytes(st.read_bytes()[:-8] + b"\x00" * 8)  # the bytes of another save, the header of this one
    again = Learner(LearnerConfig(directory=str(tmp_path)), StandInBus("learner"))
    again.start()
    assert again.package is None and again.version == 1  # not republished; numbering goes on from it
    with pytest.raises(wlib.WeightsRejected):
        wlib.check_sha256(wlib.load(tmp_path, "assist_policy"))


def test_a_fresh_learner_numbers_its_policies_above_the_one_acting(tmp_path):
    """A learner started on another machine (or with a new directory) counted from v1 again, and assist,
    running v7 from its own store, refused v1..v7 as not newer: the transitions it learns from say which
    policy acted, and its next policy is numbered above that."""

    from hilo.core import keys
    from hilo.core import messages as m
    from hilo.learner.service import Learner, LearnerConfig, policy_version_number

    labels = ("v7:1a2b3c4d", "v12", "", "7", "vx:1", "v99999999999:a", "v\u00b2:ab", "v" + "9" * 5000)
    assert [policy_version_number(x) for x in labels] == [7, 12, 0, 0, 0, 0, 0, 0]
    svc = Learner(LearnerConfig(directory=str(tmp_path)), StandInBus("learner"))
    svc.start()
    for label in ("v3:00000000", "v7:1a2b3c4d", "", "v5:00000000"):
        t = m.Transition(robot="arm1", robot_state=[0.1, 0.0, 1.0, 1.0], action=[1.0], policy_version=label)
        t.next_state.extend([0.12, 0.1, 0.9, 1.0])
        svc.on_transition(t, svc.key(keys.TRANSITIONS))
    assert svc.seen_version == 7
    tensors = _linear_policy_tensors(torch.zeros(1, 4, dtype=torch.float64))
    svc.trainer = _trainer_returning(tensors)
    svc._iterate((np.zeros((3, 4)), np.zeros((3, 1)), np.zeros((3, 4))))
    assert svc.failures == 0, svc.last_error
    assert svc.package.version == 8 and svc.version == 8


def test_assist_with_a_trusted_key_that_is_not_one_is_a_configuration_error():
    """It raised a traceback at start (exit 1, restarted by the launcher in a loop)."""
    from hilo.assist import service as svc_mod
    from hilo.assist.policy_store import PolicyStoreConfig
    from hilo.core.service import BadConfiguration

    for key in ("not hex", "beef"):
        cfg = svc_mod.AssistConfig(policy=PolicyStoreConfig(directory="", trusted_keys={"learner": key}))
        with pytest.raises(BadConfiguration, match="trusted_keys.learner"):
            svc_mod.Assist(cfg, StandInBus("assist"))


@pytest.mark.parametrize("jitter_ms", [0.0, 10.0])
def test_sim_joint_publishes_truth_every_5_steps_however_late_its_ticks(jitter_ms):
    """Truth came every truth_every steps of one tick, not of all: with ticks up to 10 ms late, a
    tick caught up 3-7 steps and truth/joint came at 32 Hz instead of 50."""
    from hilo.algorithms.assisted_arm import ArmConfig, EmgSynthConfig
    from hilo.canbus.interfaces import CanConfig
    from hilo.core import keys
    from hilo.sim.joint import SimJoint, SimJointConfig

    cfg = SimJointConfig(
        arm=ArmConfig(synth=EmgSynthConfig(texture="gaussian")),
        can=CanConfig(interface="virtual", channel=f"truth-rate-{jitter_ms}"),
    )
    sim = SimJoint(cfg, StandInBus("sim"))
    sim.start()
    try:
        rng = np.random.default_rng(0)
        sim.t0 = 0.0
        for k in range(250):  # 5 s of 20 ms ticks, each late by up to jitter_ms
            sim.tick(0.0003 + 0.02 * k + rng.uniform(0.0, jitter_ms * 1e-3))
    finally:
        sim.stop()
    truth = sim.bus.pubs[keys.truth(cfg.robot, "joint")].sent
    steps = round(sim.world.t / sim.world.dt)
    assert steps >= 1245  # 4.98 s of 4 ms steps at least
    assert len(truth) == steps // 5  # 50 Hz


def test_the_live_envelope_at_each_reach_start_is_the_pre_tension_and_the_worlds_own():
    """The world's reset pre-tensed the subject through its own EMG chain only, and reset that chain:
    `hilo emg`, fed the published raw stream, read each reach's x_0 as the previous reach relaxed
    (E 0.13-0.20 / 0.34-0.44 against mu_0 = 1.5), and its first windows off the arm's by up to 0.2."""
    from hilo.algorithms.assisted_arm import ArmConfig, EmgSynthConfig
    from hilo.sim.joint import JointWorld, SimJointConfig

    w = JointWorld(SimJointConfig(arm=ArmConfig(synth=EmgSynthConfig(texture="gaussian"))))
    pipe = EmgPipeline()
    felt, starts, bus_e, buf, now = [], [], [], [], 0.0
    for _ in range(4 * (750 + 25)):  # four reaches, each after its pre-tension
        buf.append(w.step(0.0))
        if w.k % 25 == 0:  # a control boundary: the E the arm felt over the last window
            felt.append(w.env._ring.sum(axis=0).copy())
            if w.k == 0:
                starts.append(len(felt) - 1)
        if len(buf) == 5:
            now += 0.02
            bus_e += [e.e for e in pipe.feed(np.array(buf, dtype=np.float32), 250.0, now, int(now * 1e9))]
            buf = []
    felt, bus_e = np.array(felt), np.array(bus_e)
    assert len(felt) == len(bus_e) == 4 * 31 and starts == [0, 31, 62, 93]
    # after the first reach (the two chains started from different states) they agree to rounding
    np.testing.assert_allclose(bus_e[31:], felt[31:], atol=1e-4)
    for i in starts[1:]:  # x_0 on the bus: the onset co-contraction, mu_0 = 1.5
        assert np.all(np.abs(bus_e[i] - 1.5) < 0.8), bus_e[i]


@pytest.mark.parametrize(
    "setting, says",
    [
        ({"pretension_s": -0.1}, "pretension_s"),  # never began a reach: t and x_0 never reset
        ({"pretension_s": 0.0}, "pretension_s"),  # no pre-tension: the reach began relaxed, not at mu_0
        ({"episode_s": 3.02}, "episode_s"),  # reaches after the first off hilo emg's windows
        ({"rest_s": 0.05}, "rest_s"),
    ],
)
def test_sim_joint_refuses_lengths_off_the_e_windows(setting, says, capsys):
    from hilo.canbus.interfaces import CanConfig
    from hilo.sim.joint import SimJoint, SimJointConfig

    cfg = SimJointConfig(can=CanConfig(interface="virtual", channel="windows"), **setting)
    with pytest.raises(SystemExit) as e:
        SimJoint(cfg, StandInBus("sim")).start()
    assert e.value.code == 2 and says in capsys.readouterr().err
