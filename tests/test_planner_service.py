"""`hilo planner` as a process: forecasts in, commands, rollouts and transitions out; policy weights
from the bus checked and swapped live; a lost user gives a smooth stop."""

from __future__ import annotations

import time

import pytest
import torch
from support import spawn, stop, wait_for

from hilo.core import keys
from hilo.core import messages as m
from hilo.core.bus import Bus
from hilo.models import policy as policy_model
from hilo.models import weights
from hilo.models.weights_msg import to_message

pytestmark = pytest.mark.integration
R = "plan1"


def _forecast(t: float, lost: bool = False) -> m.HumanForecast:
    """A user 0.7 m behind the robot (at the origin, facing +x) walking at 0.8 m/s along +x."""
    f = m.HumanForecast(dt=0.028)
    x0 = -0.7 + 0.8 * t
    for k in range(10):
        f.states.add(x=x0 + 0.8 * 0.028 * (k + 1), y=0.0, vx=0.8, vy=0.0)
        f.coupling.add(separation=0.7, bearing=0.0)
    f.current.com.x, f.current.com.vx = x0, 0.8
    f.current.lost = lost
    return f


def test_planner_service(router, tmp_path):
    planner = spawn(
        ["planner", "--set", f"robot={R}", "--set", f'save_dir="{tmp_path}"', "--set", "health_period_s=0.2"]
    )
    cmds: list[m.VelocityCommand] = []
    rollouts: list[m.Rollouts] = []
    transitions: list[m.Transition] = []
    health: list[m.Health] = []
    try:
        with Bus(robot=R, service="probe") as bus:
            bus.subscribe(keys.key(R, keys.CMD), lambda msg, k: cmds.append(msg))
            bus.subscribe(keys.key(R, keys.ROLLOUTS), lambda msg, k: rollouts.append(msg))
            bus.subscribe(keys.key(R, keys.TRANSITIONS), lambda msg, k: transitions.append(msg))
            bus.subscribe(keys.health(R, "planner"), lambda msg, k: health.append(msg))
            assert wait_for(lambda: bus.alive_now(keys.alive_all(R)) == [f"hilo/{R}/alive/planner"], 20), (
                planner.stderr.read()
            )
            fpub = bus.publisher(keys.key(R, keys.FORECAST))
            opub = bus.publisher(keys.key(R, keys.ODOM))  # drive's odometry: no plan without it
            wpub = bus.publisher(keys.weights(R, "policy"), block=True)  # as the learner: never dropped
            t0 = time.monotonic()
            for i in range(60):
                opub.put(
                    m.Odometry(v=cmds[-1].v, w=cmds[-1].w) if cmds else m.Odometry()
                )  # the wheels follow
                fpub.put(_forecast(i * 0.028), source_stamp_ns=m.now_ns())
                time.sleep(0.028)
            assert wait_for(lambda: len(cmds) >= 50, 5)
            assert sum(c.mode == "policy_mpc" for c in cmds) >= 45  # a loaded machine may stall a tick
            assert cmds[-1].v > 0.2  # follows the walking user forward
            assert rollouts[-1].n_samples == 50 and len(rollouts[-1].sampled_xy) == 50 * 10 * 2
            assert len(rollouts[-1].executed_xy) == 10 * 2  # what runs, beside the samples
            assert len(transitions[-1].human_forecast) == 40 and len(transitions[-1].action) == 2
            # Weights: a corrupted package is rejected, a good one swapped in live (the committed tensors
            # as version 7: an untrained net swapped in left the rest of the test to its random output)
            from dataclasses import replace

            from hilo.planner.service import PlannerServiceConfig

            good = replace(weights.load(PlannerServiceConfig().weights_dir, "policy"), version=7)
            bad = to_message(good)
            bad.sha256 = "0" * 64
            wpub.put(bad)
            wpub.put(to_message(good))
            # the user walks on meanwhile: health names the policy only while it plans, and the swap
            # and a health message both had to land within stale_after_s of the last forecast (it
            # failed that race on a quiet machine too)
            deadline, i = time.monotonic() + 5.0, 60
            while not any("policy v7" in h.detail for h in health) and time.monotonic() < deadline:
                opub.put(m.Odometry(v=cmds[-1].v, w=cmds[-1].w))
                fpub.put(_forecast(i * 0.028), source_stamp_ns=m.now_ns())
                i += 1
                time.sleep(0.028)
            assert any("policy v7" in h.detail for h in health), [h.detail for h in health[-3:]]
            assert any(h.dropped.get("weights_sha256", 0) == 1 for h in health)
            assert (tmp_path / "policy.safetensors").exists()  # the last good weights persist
            # The user is lost: commands ramp down smoothly to zero.
            n = len(cmds)
            for i in range(40):
                opub.put(
                    m.Odometry(v=cmds[-1].v, w=cmds[-1].w) if cmds else m.Odometry()
                )  # the wheels follow
                fpub.put(_forecast(2.0 + i * 0.028, lost=True), source_stamp_ns=m.now_ns())
                time.sleep(0.028)
            stops = [c for c in cmds[n:] if c.mode == "stop"]
            assert len(stops) > 10
            vs = [c.v for c in stops]
            assert all(b <= a + 1e-9 for a, b in zip(vs, vs[1:], strict=False))
            assert all((a - b) / 0.028 < 0.3 * 1.5 for a, b in zip(vs, vs[1:], strict=False))
            # Forecasts resume, then stop coming (intention died): after stale_after_s, the same smooth stop.
            for i in range(40):
                opub.put(
                    m.Odometry(v=cmds[-1].v, w=cmds[-1].w) if cmds else m.Odometry()
                )  # the wheels follow
                fpub.put(_forecast(i * 0.028), source_stamp_ns=m.now_ns())
                time.sleep(0.028)
            assert wait_for(lambda: cmds[-1].mode == "policy_mpc" and cmds[-1].v > 0.2, 5)
            n, t_last = len(cmds), time.monotonic()
            assert wait_for(lambda: sum(c.mode == "stop" for c in cmds[n:]) > 10, 5)
            stale = [c for c in cmds[n:] if c.mode == "stop"]
            vs = [c.v for c in stale]
            assert vs[0] > 0.0 and all(b <= a + 1e-9 for a, b in zip(vs, vs[1:], strict=False))
            assert time.monotonic() - t_last < 5
            assert time.monotonic() - t0 < 40
    finally:
        assert stop(planner) == 0


def test_planner_refuses_to_run_without_weights(router, tmp_path):
    """Absent or unreadable weights: exit 2 (a configuration error, which `hilo launch` does not restart
    in a loop) with one line that says what to do, and no traceback."""
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "policy.safetensors").write_bytes(b"")
    (tmp_path / "bad" / "policy.json").write_text("{not json")
    for d, why in ((tmp_path, "run `hilo train policy`"), (tmp_path / "bad", "rejected (format)")):
        p = spawn(["planner", "--set", f'weights_dir="{d}"'])
        p.wait(30)
        err = p.stderr.read()
        assert p.returncode == 2, err
        assert "Traceback" not in err and why in err, err
        assert [line for line in err.splitlines() if "bad configuration" in line], err
    torch.manual_seed(0)


def test_kinematic_mode_takes_the_tuned_gains(router, tmp_path):
    """In kinematic mode the service drives with the gains `--tune-kinematic` wrote (the evaluated
    ones), not the dataclass defaults; without the file, the configured ones."""
    import json

    from hilo.core import config
    from hilo.planner.service import PlannerService, PlannerServiceConfig

    f = tmp_path / "gains.json"
    f.write_text(json.dumps({"gains": {"k_separation": 0.7, "k_heading": 1.1, "k_bearing": 0.2}}))
    # configured gains unlike both the defaults and the committed file's: kept when there is no file
    configured = ["planner.kinematic.k_separation=0.9", "planner.kinematic.k_heading=0.8"]
    for path, want in ((f, (0.7, 1.1, 0.2)), (tmp_path / "absent.json", (0.9, 0.8, 0.0))):
        sets = ['planner.mode="kinematic"', f'kinematic_gains_file="{path}"', *configured]
        cfg = config.load(PlannerServiceConfig, None, sets)
        with Bus(robot=R, service="planner") as bus:
            svc = PlannerService(cfg, bus)
            svc.start()
            g = svc.planner.config.kinematic
            svc.stop()
        got = (g.k_separation, g.k_heading, g.k_bearing)
        assert got == want


def test_the_tracked_gait_phase_reaches_the_planner_once_a_stride_is_known(router):
    """hilo sensing sends gait phase 0 and stride 0 until it has seen a stride: the planner gets no
    phase then, and the tracker's phase after (the sway filter keys on it)."""
    from hilo.core import config
    from hilo.planner.service import PlannerService, PlannerServiceConfig

    cfg = config.load(PlannerServiceConfig, None, [f'robot="{R}"'])
    with Bus(robot=R, service="planner") as bus:
        svc = PlannerService(cfg, bus)
        svc.start()
        seen = []
        plan = svc.planner.plan
        svc.planner.plan = lambda *a, **kw: (seen.append(kw.get("gait_phase")), plan(*a, **kw))[1]
        svc.on_odom(m.Odometry(), keys.key(R, keys.ODOM))
        f = _forecast(0.0)
        f.header.source_stamp_ns = m.now_ns()
        svc.on_forecast(f, keys.key(R, keys.FORECAST))
        f.current.gait_phase, f.current.stride_length = 2.5, 1.2
        svc.on_forecast(f, keys.key(R, keys.FORECAST))
        svc.stop()
    assert seen == [None, pytest.approx(2.5)]


def _in_process(bus, *sets: str):
    from hilo.core import config
    from hilo.planner.service import PlannerService, PlannerServiceConfig

    svc = PlannerService(config.load(PlannerServiceConfig, None, [f'robot="{R}"', *sets]), bus)
    svc.start()
    return svc


@pytest.mark.parametrize(("n_in", "n_out"), [(6, 2), (4, 1)])
def test_live_weights_that_do_not_fit_the_planner_are_rejected(router, n_in, n_out):
    """A policy of other input or output sizes verified against its own architecture and was swapped
    in: every forecast then raised (n_in 6: the robot stopped for good) or w came from the v output."""
    with Bus(robot=R, service="planner") as bus:
        svc = _in_process(bus)
        before = svc.policy_version
        net = policy_model.FollowPolicy(n_in=n_in, n_out=n_out)
        pkg = weights.pack("policy", net.architecture(), net.state_dict(), version=99)
        svc.on_weights(to_message(pkg), keys.weights(R, "policy"))
        assert svc.policy_version == before and svc.counters.dropped.get("weights_shape", 0) == 1
        sent = []
        svc.cmd_pub.put = lambda msg, **kw: sent.append(msg)
        svc.on_odom(m.Odometry(), keys.key(R, keys.ODOM))
        f = _forecast(0.0)
        f.header.source_stamp_ns = m.now_ns()
        svc.on_forecast(f, keys.key(R, keys.FORECAST))
        assert [c.mode for c in sent] == ["policy_mpc"]  # the policy in use still plans
        svc.stop()


def test_live_weights_with_an_architecture_that_is_not_json_are_rejected_as_such(router):
    """It raised in the handler: the bus counted a handler error and logged a traceback each time."""
    with Bus(robot=R, service="planner") as bus:
        svc = _in_process(bus)
        before = svc.policy_version
        net = policy_model.FollowPolicy()
        msg = to_message(weights.pack("policy", net.architecture(), net.state_dict(), version=99))
        msg.architecture = "{not json"
        svc.on_weights(msg, keys.weights(R, "policy"))
        assert svc.policy_version == before and svc.counters.dropped.get("weights_format", 0) == 1
        svc.stop()


def test_a_torn_save_falls_back_to_the_committed_weights(router, tmp_path):
    """save_dir's pair cut short between its two files (a power cut): the planner starts on the committed
    weights, warning, instead of refusing to start."""
    from hilo.planner.service import PlannerServiceConfig

    committed = weights.load(PlannerServiceConfig().weights_dir, "policy")
    assert committed.version not in (5, 6)  # else this test cannot tell the three apart
    net = policy_model.FollowPolicy()
    weights.save_received(weights.pack("policy", net.architecture(), net.state_dict(), version=5), tmp_path,
                          "policy", committed)  # fmt: skip
    other = policy_model.FollowPolicy()
    torn = weights.pack("policy", other.architecture(), other.state_dict(), version=6)
    weights.save_received(torn, tmp_path / "v6", "policy", committed)
    (tmp_path / "v6" / "policy.safetensors").replace(tmp_path / "policy.safetensors")  # only one file of v6
    with Bus(robot=R, service="planner") as bus:
        svc = _in_process(bus, f'save_dir="{tmp_path}"')
        assert svc.policy_version == str(committed.version)
        assert svc.planner.policy is not None
        svc.stop()


def test_a_saved_policy_loads_at_start_unless_an_update_replaced_the_committed_one(router, tmp_path):
    """The policy received last (v5) loads at the next start; once an update ships other committed
    weights (version 1 again, as every training run's), those load instead of the v5 learnt before."""
    from hilo.planner.service import PlannerServiceConfig

    shipped = weights.load(PlannerServiceConfig().weights_dir, "policy")
    net = policy_model.FollowPolicy()
    saved = tmp_path / "saved"
    weights.save_received(weights.pack("policy", net.architecture(), net.state_dict(), version=5), saved,
                          "policy", shipped)  # fmt: skip
    with Bus(robot=R, service="planner") as bus:
        svc = _in_process(bus, f'save_dir="{saved}"')
        assert svc.policy_version == "5"
        svc.stop()
        update = tmp_path / "update"
        retrained = policy_model.FollowPolicy()
        weights.save(
            weights.pack("policy", retrained.architecture(), retrained.state_dict(), version=1), update
        )
        svc = _in_process(bus, f'save_dir="{saved}"', f'weights_dir="{update}"')
        assert svc.policy_version == "1"
        svc.stop()


def test_the_stop_goes_on_from_where_the_wheels_are(router):
    """drive's stale timeout (0.1 s) is shorter than the planner's (0.15 s): by the planner's first stop
    step drive has braked already, and the stop must go on from there, not re-accelerate to the last
    command."""
    with Bus(robot=R, service="planner") as bus:
        svc = _in_process(bus)
        svc.on_odom(m.Odometry(), keys.key(R, keys.ODOM))
        f = _forecast(0.0)
        f.header.source_stamp_ns = m.now_ns()
        svc.on_forecast(f, keys.key(R, keys.FORECAST))
        svc.last_cmd[:] = (0.8, 0.5)  # the last command; the wheels at 0.77 after 50 ms of drive's ramp
        svc.on_odom(m.Odometry(v=0.77, w=0.48), keys.key(R, keys.ODOM))
        sent = []
        svc.cmd_pub.put = lambda msg, **kw: sent.append(msg)
        svc.tick(time.monotonic() + 0.2)
        half = svc.track_width_m / 2
        left, right = 0.77 - 0.48 * half, 0.77 + 0.48 * half  # the wheels, each slower than commanded
        right -= 0.3 * 0.028  # the faster one slows, the slower holds
        assert sent[0].mode == "stop"
        assert (sent[0].v, sent[0].w) == pytest.approx(((left + right) / 2, (right - left) / (2 * half)))
        svc.stop()


def test_no_plan_from_an_old_scan_without_odometry_on_another_grid_or_without_the_user_state(router):
    """Stale by its source stamp however fresh it arrives (a backlog of forecasts from 3 s ago drove
    the robot at 0.8 m/s after where the user had been); no odometry yet, or none for 0.2 s (the pose
    was (0, 0, 0)); a forecast on a 0.1 s grid (its steps read as 28 ms: v 0.99 instead of 0.81 m/s);
    one without the user's current state (read as not lost), or without the coupling (every mode raised
    on it). Each gives no command, counted, and health says why (a lost user too: it had said "no fresh
    forecast", sending the engineer to intention); a fresh forecast with fresh odometry plans again."""
    with Bus(robot=R, service="planner") as bus:
        svc = _in_process(bus)
        sent = []
        svc.cmd_pub.put = lambda msg, **kw: sent.append(msg)
        fkey, okey = keys.key(R, keys.FORECAST), keys.key(R, keys.ODOM)

        def forecast(age_s=0.0, **kw):
            f = _forecast(0.0, **kw)
            f.header.source_stamp_ns = m.now_ns() - int(age_s * 1e9)
            return f

        svc.on_forecast(forecast(), fkey)  # no odometry heard yet
        assert sent == [] and svc.counters.dropped.get("no_odometry") == 1
        assert svc.health_state()[1] == "no plan: no odometry: smooth stop"
        svc.on_forecast(forecast(lost=True), fkey)
        assert svc.health_state()[1] == "no plan: the user is lost: smooth stop"
        svc.on_odom(m.Odometry(), okey)
        svc.on_forecast(forecast(age_s=3.0), fkey)
        assert sent == [] and svc.counters.dropped.get("forecast_too_old") == 1
        assert "forecast of a scan 3.0" in svc.health_state()[1]
        f = forecast()
        f.dt = 0.1
        svc.on_forecast(f, fkey)
        assert "forecast steps 0.1 s, the planner 0.028 s" in svc.health_state()[1]
        f = forecast()
        f.ClearField("current")
        svc.on_forecast(f, fkey)
        assert "without the user's current state" in svc.health_state()[1]
        f = forecast()
        f.ClearField("coupling")  # valid on the bus (an intention without a coupling model)
        svc.on_forecast(f, fkey)
        assert "without the coupling" in svc.health_state()[1]
        assert sent == [] and svc.counters.dropped.get("forecast_dt") == 1
        assert svc.counters.dropped.get("forecast_without_current") == 1
        assert svc.counters.dropped.get("forecast_without_coupling") == 1
        svc.on_forecast(forecast(), fkey)
        assert [c.mode for c in sent] == ["policy_mpc"] and svc.health_state()[
            0
        ] == m.health_pb2.SERVICE_STATE_OK
        svc._odom_t -= 0.3  # drive's odometry stopped 0.3 s ago
        svc.on_forecast(forecast(), fkey)
        assert len(sent) == 1 and svc.counters.dropped.get("no_odometry") == 2
        svc.stop()


def test_weights_older_than_the_policy_in_use_are_not_swapped_in(router):
    """An older policy (a recording replayed with --allow-weights, a learner started over) replaced the
    newer one and was saved over it: the robot restarted on it. Now it is counted and left out; the
    one in use republished is left out quietly."""
    with Bus(robot=R, service="planner") as bus:
        svc = _in_process(bus)
        net = policy_model.FollowPolicy()
        key = keys.weights(R, "policy")
        for version in (99, 98, 99):
            svc.on_weights(
                to_message(weights.pack("policy", net.architecture(), net.state_dict(), version=version)), key
            )
        assert svc.policy_version == "99" and svc.counters.dropped.get("weights_version") == 1
        svc.stop()


def test_a_stop_that_would_never_stop_or_an_unreadable_key_is_a_configuration_error(router, tmp_path):
    """stop_decel_mps2 0 or below had the stop republish the last command every tick, fresh to drive,
    for good (0.8 m/s on with the user lost); a trusted key that is not hex raised a traceback (exit 1,
    restarted in a loop); a drive file without its measured track: each refused at start."""
    from hilo.core import config
    from hilo.core.service import BadConfiguration
    from hilo.planner.service import PlannerService, PlannerServiceConfig

    unmeasured = tmp_path / "drive.toml"
    unmeasured.write_text("[wheels.geometry]\nwheel_radius_m = 0.0\ntrack_width_m = 0.0\n")
    for sets, why in (
        (["stop_decel_mps2=0.0"], "stop_decel_mps2"),
        (["stop_decel_mps2=-0.3"], "stop_decel_mps2"),
        (["stop_decel_mps2=nan"], "stop_decel_mps2"),
        (['trusted_keys={learner="not hex"}'], "learner"),
        ([f'drive_config="{unmeasured}"'], "track_width_m"),
    ):
        cfg = config.load(PlannerServiceConfig, None, [f'robot="{R}"', *sets])
        with Bus(robot=R, service="planner") as bus:
            with pytest.raises(BadConfiguration, match=why):
                PlannerService(cfg, bus).start()


def test_the_stop_brakes_wheel_by_wheel_at_the_track_of_drives_file(router, tmp_path):
    """The smooth stop of a (0.8 m/s, 1 rad/s) turn on the drive file's track: no wheel's rim slows by
    more than stop_decel_mps2 per tick or ever speeds up, the turn straightens out, and both stop
    together when the outer rim has braked to zero (slowing v and decaying w apart braked the outer
    wheel at 1.25 m/s^2 through drive's filter and sped the inner one up). The turn after the loss:
    about half what keeping the curvature gives (1.0 against 1.85 rad)."""
    drive = tmp_path / "drive.toml"
    drive.write_text("[wheels.geometry]\nwheel_radius_m = 0.1\ntrack_width_m = 0.62\n")
    with Bus(robot=R, service="planner") as bus:
        svc = _in_process(bus, f'drive_config="{drive}"')
        assert svc.track_width_m == 0.62
        svc.on_odom(m.Odometry(v=0.8, w=1.0), keys.key(R, keys.ODOM))
        svc.last_cmd[:] = (0.8, 1.0)
        svc._lost = True
        sent = []
        svc.cmd_pub.put = lambda msg, **kw: sent.append(msg)
        now = time.monotonic()
        for k in range(400):
            svc.tick(now + 0.028 * k)
        svc.stop()
    step = 0.3 * 0.028
    prev, prev_w = (0.8 - 0.31, 0.8 + 0.31), 1.0
    for c in sent:
        left, right = c.v - c.w * 0.31, c.v + c.w * 0.31
        assert -1e-9 <= prev[0] - left <= step + 1e-9 and -1e-9 <= prev[1] - right <= step + 1e-9
        assert 0.0 <= c.w <= prev_w + 1e-12  # straightening out
        prev, prev_w = (left, right), c.w
    assert sent[-1].v == 0.0 and sent[-1].w == 0.0
    assert len(sent) == pytest.approx((0.8 + 0.31) / step, abs=2)  # the outer rim at the ramp
    turned = sum(c.w for c in sent) * 0.028
    kept = 1.0 * (0.8 + 0.31) / 0.3 / 2  # both wheels scaled alike: w falls linearly to 0 as well
    assert turned < 0.6 * kept


def test_committed_weights_start_with_trusted_keys_and_unsigned_bus_weights_do_not_swap_in(router):
    """Configured signers guard the weights from the bus; the committed ones are the deployment's own
    files and nothing signs them (with keys set, the planner refused to start on them). From the bus:
    unsigned and foreign-signed weights are dropped, the trusted signer's swap in."""
    import dataclasses

    priv, pub = weights.generate_key()
    other_priv, _ = weights.generate_key()
    with Bus(robot=R, service="planner") as bus:
        svc = _in_process(bus, f'trusted_keys={{learner="{pub.hex()}"}}')
        newer = dataclasses.replace(
            svc.committed, version=svc.committed.version + 1, signature=b"", signer=""
        )
        wkey = keys.weights(R, "policy")
        svc.on_weights(to_message(newer), wkey)
        svc.on_weights(to_message(weights.sign(dataclasses.replace(newer), other_priv, "learner")), wkey)
        assert svc.counters.dropped.get("weights_signature") == 2
        assert svc.policy_version == str(svc.committed.version)
        svc.on_weights(to_message(weights.sign(dataclasses.replace(newer), priv, "learner")), wkey)
        assert svc.policy_version == str(newer.version)
        svc.stop()


def test_a_save_dir_that_is_the_weights_dir_is_a_configuration_error(router, tmp_path):
    """Received weights saved over the committed ones would load as committed at the next start: trusted
    where they lie, their signature never checked again."""
    from hilo.core import config
    from hilo.core.service import BadConfiguration
    from hilo.planner.service import DEFAULT_WEIGHTS, PlannerService, PlannerServiceConfig

    cfg = config.load(PlannerServiceConfig, None, [f'robot="{R}"', f'save_dir="{DEFAULT_WEIGHTS}/."'])
    with Bus(robot=R, service="planner") as bus:
        with pytest.raises(BadConfiguration, match="overwrite the committed"):
            PlannerService(cfg, bus).start()
