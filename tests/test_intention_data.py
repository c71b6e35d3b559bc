"""Intention models on the real data: baselines reproduce the data README, the split is by trial,
the committed weights verify and beat constant velocity on held-out walking."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hilo.data import ethucy, splits
from hilo.intention import data as idata
from hilo.intention import metrics
from hilo.intention.predictor import WEIGHTS_DIR, IntentionPredictor
from hilo.models import coupling as cm
from hilo.models import humim as hm
from hilo.models import weights


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_split_is_by_subject(shared_data):
    sp = idata.walking_split()
    names = [[t.meta["name"] for t in part] for part in (sp.train, sp.val, sp.test)]
    assert sum(map(len, names)) == 20 and len(set().union(*map(set, names))) == 20
    assert set(names[2]) == set(idata.TEST_TRIALS)
    # the following evaluation's trials are held out of the intention models too (no leak through HuMIM)
    assert set(splits.FOLLOWING_TEST) <= set(names[2]) and len(names[0]) == 6
    # no held-out trial's subject trains or picks the epoch (sample_26's five Hybrid walks were split
    # 2 / 1 / 2 over train, val and test)
    assert not splits.shared_subjects(names[0] + names[1], names[2])
    assert not splits.shared_subjects(names[0], names[1])


def test_baselines_reproduce_the_readme(shared_data):
    # data README: constant velocity 2.1 / 4.5 cm, hold 17.5 / 31.8 cm at 10 x 28 ms, all trials
    trials = idata.walking_split()
    h, f = idata.stack_windows(trials.train + trials.val + trials.test, 20, 10)
    cv = metrics.summary(metrics.constant_velocity(h, 10, 0.028, "diff2"), f)
    hold = metrics.summary(metrics.hold(h, 10), f)
    assert abs(100 * cv["ade_m"] - 2.1) < 0.1 and abs(100 * cv["fde_m"] - 4.5) < 0.1
    assert abs(100 * hold["ade_m"] - 17.5) < 0.2 and abs(100 * hold["fde_m"] - 31.8) < 0.2


def _forecast(model, h):
    with torch.inference_mode():
        return model(torch.as_tensor(h, dtype=torch.float32)).numpy()


def test_committed_humim_models_beat_cv_on_a_held_out_trial(shared_data):
    """humim_mocap on the mocap CoM, and humim (fine-tuned from it) on the tracker's output, each
    below constant velocity on a trial neither trained on."""
    from hilo.intention import tracked

    mocap_pkg, pkg = weights.load(WEIGHTS_DIR, "humim_mocap"), weights.load(WEIGHTS_DIR, "humim")
    mocap = weights.verify(mocap_pkg, hm.build, expected_model=hm.MODEL_NAME)
    model = weights.verify(pkg, hm.build, expected_model=hm.MODEL_NAME)
    assert pkg.meta["finetuned_from"] == mocap_pkg.sha256
    name = "sample_26__Walking_Hybrid_1_2"
    for p in (mocap_pkg, pkg):
        assert name not in p.meta["training"]["split"]["train"] + p.meta["training"]["split"]["val"]
    tr = next(t for t in idata.walking_split().test if t.meta["name"] == name)
    cfg = model.cfg
    h, f = idata.windows(idata.states(tr), cfg.history, cfg.horizon)
    ours = metrics.summary(_forecast(mocap, h), f)
    cv = metrics.summary(metrics.constant_velocity(h, 10, cfg.dt_s, "state"), f)
    assert ours["ade_m"] < cv["ade_m"] and ours["fde_m"] < cv["fde_m"]
    h, f = tracked.tracked_windows([tr], cfg.history, cfg.horizon)
    assert len(h) > 40 and np.isfinite(h).all()
    ours = metrics.summary(_forecast(model, h), f)
    for kind in ("state", "diff2"):
        cv = metrics.summary(metrics.constant_velocity(h, 10, cfg.dt_s, kind), f)
        assert ours["ade_m"] < cv["ade_m"] and ours["fde_m"] < cv["fde_m"]


def test_committed_coupling_verifies_and_predictor_loads(shared_data):
    pkg = weights.load(WEIGHTS_DIR, "coupling")
    weights.verify(pkg, cm.build, expected_model=cm.MODEL_NAME)
    p = IntentionPredictor.from_dir()
    assert p.coupling is not None
    tr = idata.walking_split().test[0]
    from hilo.intention.coupling_data import coupling_series

    s, c = idata.states(tr), coupling_series(tr)
    for i in range(25):
        st, cp = p.update("t", s[i], c[i])
    assert st.shape == (10, 4) and cp.shape == (10, 2) and np.all(np.isfinite(cp))


def test_ethucy_variants_never_saw_their_test_scene(shared_data):
    for scene in ethucy.SCENES:
        pkg = weights.load(WEIGHTS_DIR, f"humim_ethucy_{scene}")
        weights.verify(pkg, hm.build, expected_model=hm.MODEL_NAME)
        assert pkg.meta["test_scene"] == scene
        trained = {idata.recording(f) for f in pkg.meta["training"]["split"]["train_files"]}
        assert trained and not trained & {idata.recording(p) for p in ethucy.split_files(scene, "test")}
