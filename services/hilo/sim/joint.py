"""`hilo sim joint`: the assisted joint's world at the hardware's own interfaces.

The paper's one-link arm and a simulated subject who drives it through EMG
(hilo.algorithms.assisted_arm), in real time: physics and EMG every 4 ms of simulated time, kept
on the wall clock (each tick advances the simulation to now in whole 4 ms steps, so a late tick
catches up instead of stretching time). Interfaces, as the hardware would present them:

- raw EMG on `emg/raw`, as an EMG device publishes it: 250 Hz, two channels (`r`, `l`: the
  agonist E_r and antagonist E_l), in blocks of `block_samples` (5 samples = 20 ms: one E window
  of 25 samples is exactly 5 blocks, and 20 ms keeps the envelope's latency low);
- the joint's motor as an emulated ODrive axis (node `joint_node`) in torque mode on the CAN bus:
  `hilo drive` (kind joint) arms it and sends CANSimple Set_Input_Torque; the axis applies its own
  limits and the arm feels ``tau = u + K_r E_r - K_l E_l`` with u the axis' motor torque; the
  encoder estimates the emulator sends back are the arm's angle and velocity (the emulator's
  ``external_dynamics``: the arm physics owns the motion, the emulator reports it);
- ground truth on `truth/joint` (theta, theta_dot, target; `trajectory` names the episode), read
  only by evaluation and monitors.

Episode protocol (the paper's reaching task, Sec. V): the subject reaches from theta = 0 for the
target pi/2 during `episode_s` = 3 s (the prediction horizon); then, after `rest_s` with the arm
held at 0 and the subject relaxed (0 by default: reaches follow each other, as PILCO's rollouts do),
the simulated arm is put back at 0 at rest with a fresh noise stream and the subject pre-tenses at
the paper's E0 = 1.5 (mu_0) for `pretension_s`, the arm held, before it reaches again (the first
reach too). The pre-tension goes out on `emg/raw` like any EMG, so the envelope `hilo emg` computes
for the window that ends at a reach's start is the onset level, as x_0 is offline; the world's own
EMG chain (the E the arm feels) runs on through it, never reset, as `hilo emg`'s does. A reset
shows on the bus only as the arm's jump back to 0; the learner drops the one transition that spans
it. `pretension_s` is one E window (0.1 s) by default: that transition spans the jump, so no
transition of the held arm (where u moves nothing) reaches the learner; a longer pre-tension adds
such transitions, one per extra 0.1 s. Episode, rest and pre-tension are whole 25-sample windows,
so the E windows of `hilo emg` and of the world stay aligned."""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from hilo.algorithms.assisted_arm import ArmConfig, AssistedArmEnv
from hilo.algorithms.emg_processing import PAPER_WINDOW
from hilo.canbus.interfaces import CanConfig
from hilo.core import keys
from hilo.core import messages as m
from hilo.core.service import BadConfiguration, Service, ServiceConfig, run

log = logging.getLogger(__name__)

CHANNELS = ("r", "l")


@dataclass
class SimJointConfig(ServiceConfig):
    robot: str = "arm1"
    arm: ArmConfig = field(default_factory=ArmConfig)
    seed: int = 0
    can: CanConfig = field(default_factory=lambda: CanConfig(interface="remote"))
    joint_node: int = 2  # drive's joint_node default
    # ODrive's default encoder rate (10 ms); drive ticks at 100 Hz on it
    encoder_period_s: float = 0.01
    watchdog_timeout_s: float = 0.5  # as the wheel axes: drive feeds it at 100 Hz
    #: EMG samples per `emg/raw` block (5 x 4 ms = 20 ms; 25 / 5 blocks per E window).
    block_samples: int = 5
    episode_s: float = 3.0  # the paper's horizon: one reach
    rest_s: float = 0.0  # arm held at 0, subject relaxed, between reaches
    #: Arm held at 0, subject at the onset co-contraction (mu_0), before each reach, on `emg/raw`:
    #: rounded up to whole 25-sample E windows (module docstring).
    pretension_s: float = 0.1
    #: Ground truth every this many physics steps (5: 50 Hz).
    truth_every: int = 5
    #: Stop after this many episodes (0: run until stopped).
    max_episodes: int = 0


class JointWorld:
    """The arm, the subject and their EMG stepped at 4 ms with the axis torque; no bus, no CAN."""

    def __init__(self, cfg: SimJointConfig):
        self.cfg = cfg
        self.env = AssistedArmEnv(cfg.arm, seed=cfg.seed)
        self.dt = self.env.physics_dt
        self.steps_per_episode = int(round(cfg.episode_s / self.dt))
        self.rest_steps = int(round(cfg.rest_s / self.dt))
        n_pre = int(round(cfg.pretension_s / self.dt))
        self.pretension_steps = n_pre + (-n_pre) % PAPER_WINDOW
        self.episode = 0
        # physics steps into the episode: the pre-tension before the reach negative, the reach from 0,
        # then the rest
        self.k = -self.pretension_steps
        self.steps = 0  # physics steps since start, all episodes and ticks
        self.t = 0.0  # simulated seconds since start
        self._begin_pretension(first=True)

    @property
    def resting(self) -> bool:
        return self.k >= self.steps_per_episode

    @property
    def pretensed(self) -> bool:
        """In the pre-tension before a reach (arm held, the onset co-contraction)."""
        return self.k < 0

    def _begin_pretension(self, first: bool = False) -> None:
        if not first:  # the env's first episode is set up already (AssistedArmEnv.__init__)
            self.env.new_episode()  # arm back at 0 at rest, subject reset, new noise stream
        if self.pretension_steps == 0:
            self.env.begin_reach()

    def step(self, u: float) -> np.ndarray:
        """One 4 ms step with axis torque u; returns the raw EMG sample (2,)."""
        env = self.env
        if self.pretensed:  # the arm is held; the subject pre-tensed at E0 (mu_0)
            raw = env.pretension_sample()
        elif self.resting:  # the arm is held; the subject is relaxed: only the electrode floor
            raw = env.synth.block(0.0, 0.0, 1)[0]
            env.physics.reset()
        else:
            raw = env.substep(u if math.isfinite(u) else 0.0)
        self.k += 1
        self.steps += 1
        self.t += self.dt
        if self.k == 0 and self.pretension_steps:
            env.begin_reach()  # x_0: E of the pre-tension's last window
        if self.k >= self.steps_per_episode + self.rest_steps:
            self.episode += 1
            self.k = -self.pretension_steps
            self._begin_pretension()
        return raw


class SimJoint(Service):
    """The assisted joint's world: raw EMG, an ODrive torque axis on CAN, ground truth."""

    name = "sim"
    config_type = SimJointConfig

    def _check_windows(self, c: SimJointConfig) -> None:
        """Episode and rest whole E windows (so that `hilo emg`'s windows end where reaches start, as
        the world's own do), a pre-tension before each reach (the subject starts it at mu_0): exit 2
        otherwise. A negative pre-tension never began a reach; 3.02 s episodes put every reach after
        the first off `hilo emg`'s windows."""
        window_s = PAPER_WINDOW * c.arm.physics_dt_s
        if not (math.isfinite(c.pretension_s) and c.pretension_s > 0):
            raise BadConfiguration(
                self.name, f"pretension_s = {c.pretension_s!r} must be > 0 (rounded up to whole E windows)"
            )
        for name, least in (("episode_s", window_s), ("rest_s", 0.0)):
            v = getattr(c, name)
            if not (math.isfinite(v) and v >= least) or abs(v / window_s - round(v / window_s)) > 1e-6:
                raise BadConfiguration(
                    self.name,
                    f"{name} = {v!r} must be a whole number of E windows ({window_s:g} s: 25 samples)",
                )

    def start(self) -> None:
        from hilo.canbus.interfaces import open_bus
        from hilo.canbus.odrive_emulator import EmulatorRunner, ODriveAxisConfig, ODriveEmulator

        c: SimJointConfig = self.config
        self._check_windows(c)
        self.world = JointWorld(c)
        self.tick_period_s = c.block_samples * self.world.dt
        axis_cfg = ODriveAxisConfig(
            node_id=c.joint_node,
            external_dynamics=True,
            encoder_period_s=c.encoder_period_s,
            watchdog_enabled=c.watchdog_timeout_s > 0,
            watchdog_timeout_s=c.watchdog_timeout_s if c.watchdog_timeout_s > 0 else 0.5,
            current_limit_a=2.0 * c.arm.u_max_nm,  # x 0.5 N m/A: the paper's +-10 N m at the axis too
        )
        self.emulator = ODriveEmulator([axis_cfg])
        self.axis = self.emulator.axis(c.joint_node)
        self.can_bus = open_bus(c.can)
        self.runner = EmulatorRunner(self.emulator, self.can_bus)
        self.runner.start()
        self.raw_pub = self.bus.publisher(self.key(keys.EMG_RAW), frame_id="emg")
        self.truth_pub = self.bus.publisher(keys.truth(c.robot, "joint"), frame_id="joint")
        self._buf: list[np.ndarray] = []
        self.t0_wall_ns = m.now_ns()
        self.t0 = time.monotonic()
        self.u_applied = 0.0
        self.u_abs_max = 0.0
        log.info(
            "arm %s, EMG texture %s, %d samples per block, episodes of %.1f s + %.1f s rest, axis node %d",
            "with gravity" if c.arm.gravity else "horizontal", self.world.env.emg_texture_source,
            c.block_samples, c.episode_s, c.rest_s, c.joint_node,
        )  # fmt: skip

    def tick(self, now: float) -> None:
        c: SimJointConfig = self.config
        w = self.world
        target_t = now - self.t0
        while w.t + w.dt <= target_t + 1e-9:
            with self.runner.lock:
                u = self.axis.torque_nm if self.axis.armed else 0.0
            raw = w.step(u)
            ph = w.env.physics
            with self.runner.lock:
                self.axis.set_state(ph.theta, ph.theta_dot)
            self.u_applied = u
            self.u_abs_max = max(self.u_abs_max, abs(u))
            self._buf.append(raw)
            stamp = self.t0_wall_ns + int(w.t * 1e9)
            if len(self._buf) >= c.block_samples:
                block = np.asarray(self._buf, dtype=np.float32)
                self._buf.clear()
                msg = m.EmgRawBlock(sample_rate_hz=1.0 / w.dt)
                msg.channels.extend(CHANNELS)
                msg.samples.extend(block.reshape(-1).tolist())
                self.raw_pub.put(msg, source_stamp_ns=stamp)
            # counted over all steps, not those of this tick: a late tick's catch-up keeps 50 Hz
            if w.steps % c.truth_every == 0:
                truth = m.SimTruth(
                    theta=float(ph.theta),
                    theta_dot=float(ph.theta_dot),
                    target=float(c.arm.target_rad),
                    trajectory=f"episode-{w.episode}",
                    profile="rest" if w.resting else "pretension" if w.pretensed else "reach",
                )
                self.truth_pub.put(truth, source_stamp_ns=stamp)
        if c.max_episodes and w.episode >= c.max_episodes:
            log.info("%d episodes done", w.episode)
            self.request_stop()

    def health_state(self) -> tuple[int, str]:
        w = getattr(self, "world", None)
        if w is None:
            return m.health_pb2.SERVICE_STATE_STARTING, "starting"
        armed = self.axis.armed
        return (
            m.health_pb2.SERVICE_STATE_OK,
            f"episode {w.episode}, t {w.t:.1f} s, axis {'armed' if armed else 'idle'}, "
            f"u {self.u_applied:+.2f} N m (|u| max {self.u_abs_max:.2f})",
        )

    def stop(self) -> None:
        if getattr(self, "runner", None) is not None:
            self.runner.stop()
            self.can_bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    return run(SimJoint, argv)


if __name__ == "__main__":
    sys.exit(main())
