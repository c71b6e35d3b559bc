"""`hilo eval base-response`: the command delay and velocity lag fitted from a recording recover what
the stepped base (walker_world.base) was given, from its motion per tick (as the simulator's truth) or
from velocity samples (as odometry), through a real MCAP file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hilo.algorithms.walker_world import base as B
from hilo.evaluation import base_response as R
from hilo.planner.eval_following import deployed_base_config

DT = 0.028


def _commands(n: int, seed: int = 0) -> np.ndarray:
    """A planner's commands, one per scan: smooth speed changes with tick-to-tick jitter in w."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    v = np.clip(0.7 + 0.4 * np.sin(0.5 * t) + 0.05 * rng.standard_normal(n), 0.0, 1.5)
    w = 0.6 * np.sin(0.8 * t) + 0.15 * rng.standard_normal(n)
    return np.stack([v, w], 1)


def _stepped(cmds: np.ndarray, delay: float, tau: float, end_velocity: bool = False) -> np.ndarray:
    """The stepped base's mean (v, w) over each tick (what the truth's poses give), or with
    end_velocity its (v, w) at the end of each tick (what odometry samples)."""
    cfg = B.BaseConfig(v_max_mps=2.0, a_max_mps2=0.8, d_max_mps2=0.5, alpha_max_radps2=3.0,
                       w_max_radps=2.0, cmd_delay_s=delay, response_tau_s=tau)  # fmt: skip
    s, out = B.BaseState(), []
    for c in cmds:
        s0 = B.BaseState(0.0, 0.0, 0.0, s.v, s.w, s.setpoint, s.command)
        s = B.step(s0, *c, DT, cfg)
        out.append((s.v, s.w) if end_velocity else (np.hypot(s.x, s.y) / DT, s.theta / DT))
    return np.array(out)


@pytest.mark.parametrize("delay, tau", [(0.025, 0.035), (0.01, 0.06), (0.0, 0.0)])
def test_fit_recovers_the_stepped_bases_response_from_its_motion_per_tick(delay, tau):
    cmds = _commands(600)
    t = np.arange(len(cmds)) * DT
    meas = _stepped(cmds, delay, tau)  # mean over [t_k, t_k + DT], stamped at its end
    limits = deployed_base_config(live_response=False)  # the drive's: 0.8 / 0.5 m/s^2, 3 rad/s^2, as _stepped
    res = R.fit(t, cmds, t + DT, meas, limits, meas_window_s=np.full(len(t), DT))
    assert res["cmd_delay_s"] == pytest.approx(delay, abs=1e-9)  # points of the 5 ms grid
    assert res["response_tau_s"] == pytest.approx(tau, abs=1e-9)
    if delay or tau:  # the same model, integrated alike (the bare step jumps to its limited speed at
        # the tick's start instead, which the 2 ms simulation ramps: 0.03 rad/s apart on these w)
        assert res["w_residual_rms_radps"] < 0.01
        assert res["bare_w_residual_rms_radps"] > 3 * res["w_residual_rms_radps"]


def test_cli_fits_a_recording_of_commands_and_odometry(tmp_path, capsys):
    from hilo.core import messages as m
    from hilo.tools.mcap_io import McapWriter

    cmds = _commands(500, seed=1)
    t = np.arange(len(cmds)) * DT
    # odometry: the stepped base's velocity (delay 20 ms, lag 40 ms), sampled at the end of each tick
    vel = _stepped(cmds, 0.02, 0.04, end_velocity=True)
    t0 = 1_800_000_000_000_000_000
    path = tmp_path / "run.mcap"
    with McapWriter(path) as w:
        events = [(tk, "cmd", c) for tk, c in zip(t, cmds, strict=True)]
        events += [(tk + DT, "odom", v) for tk, v in zip(t, vel, strict=True)]
        for tk, kind, x in sorted(events, key=lambda e: e[0]):
            msg = m.VelocityCommand(v=x[0], w=x[1]) if kind == "cmd" else m.Odometry(v=x[0], w=x[1])
            msg.header.source_stamp_ns = msg.header.publish_stamp_ns = t0 + int(round(tk * 1e9))
            w.write_message(f"hilo/walker1/{kind}", msg)
    assert R.main([str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["run"]["config"]["source"] == "odom"
    assert out["metrics"]["cmd_delay_s"] == pytest.approx(0.02, abs=1e-9)  # the 5 ms grid's own point
    assert out["metrics"]["response_tau_s"] == pytest.approx(0.04, abs=1e-9)
    # a drive configuration that is not there is refused, not replaced by defaults
    assert R.main([str(path), "--drive-config", str(tmp_path / "no_such_drive.toml")]) == 2
    assert "no such file" in capsys.readouterr().err
    # a recording without commands is refused clearly
    empty = tmp_path / "empty.mcap"
    with McapWriter(empty):
        pass
    assert R.main([str(empty)]) == 2
    assert "velocity commands" in capsys.readouterr().err


def test_odometry_is_fitted_over_the_walk_only_when_the_truth_says_where_it_is():
    """The user stands for 3 s before walking: zero commands and zero odometry then, which diluted
    the residuals that the fit reports (the standstill matched every model perfectly)."""
    from types import SimpleNamespace

    from hilo.core import messages as m

    stand, n = 100, 400
    cmds = np.concatenate([np.zeros((stand, 2)), _commands(n, seed=2)])
    vel = _stepped(cmds, 0.02, 0.04, end_velocity=True)
    t = np.arange(len(cmds)) * DT
    t0 = 1_800_000_000_000_000_000

    def stamped(msg, tk):
        msg.header.source_stamp_ns = t0 + int(round(tk * 1e9))
        return msg

    cmd = [stamped(m.VelocityCommand(v=c[0], w=c[1]), tk) for tk, c in zip(t, cmds, strict=True)]
    odom = [stamped(m.Odometry(v=v[0], w=v[1]), tk + DT) for tk, v in zip(t, vel, strict=True)]
    truth = []
    for k, tk in enumerate(t + DT):
        tr = stamped(m.SimTruth(), tk)
        tr.user_com.x = 0.0 if k < stand else 0.05 * (k - stand + 1)  # first move after the standstill
        truth.append(tr)
    run = SimpleNamespace(cmd=cmd, odom=odom, truth=truth)
    res = R.from_run(run, source="odom")
    assert res["cmd_delay_s"] == pytest.approx(0.02, abs=1e-9)
    walk_odom = sum(o.header.source_stamp_ns >= truth[stand].header.source_stamp_ns for o in odom)
    assert res["measurements_count"] <= walk_odom  # the standstill's samples are not in the fit
