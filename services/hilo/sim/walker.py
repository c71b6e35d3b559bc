"""`hilo sim walker`: the walker's world at the hardware's own interfaces.

A user walks along a real trajectory (the ETH/UCY demo walk, a mocap trial, any trajectory CSV), a
Hokuyo-like laser on the rollator publishes `scan` every 28 ms, and the base is either placed on
the reference rollator's path (`base = "reference"`, until a planner drives) or driven by its two
wheel axes, emulated ODrives that answer CANSimple frames on the CAN bus (`base = "can"`): the
robot then moves only as `hilo drive` commands it. Ground truth goes to `truth/world`, read only
by evaluation and monitors."""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from hilo.algorithms.drive_control import DiffDriveGeometry
from hilo.algorithms.walker_world.profiles import ProfileConfig, start_from_standstill
from hilo.algorithms.walker_world.user import UserMotion, user_from_leg_trial, user_from_trajectory
from hilo.algorithms.walker_world.world import WalkerWorld, WorldConfig
from hilo.canbus.interfaces import CanConfig
from hilo.core import keys
from hilo.core import messages as m
from hilo.core.service import BadConfiguration, Service, ServiceConfig, run
from hilo.data.trajectory import LASER_PERIOD_S, on_grid, to_grid
from hilo.sim.messages import scan_message, truth_message

log = logging.getLogger(__name__)

AT_END = ("exit", "loop", "hold")


@dataclass
class WheelAxes:
    left_node: int = 0
    right_node: int = 1
    right_direction: int = -1  # as mounted: the right motor is mirrored (drive's config must agree)
    geometry: DiffDriveGeometry = field(default_factory=DiffDriveGeometry)


@dataclass
class SimWalkerConfig(ServiceConfig):
    #: "demo" (recordings/ethucy_walk.csv), "walking:<trial>" (a mocap trial: its own leg markers
    #: where it has them), or "csv:<path>" (t,x,y[,vx,vy] in the recordings' format; resampled to the
    #: laser's scan time if sampled at another, velocities from the positions where it has none).
    trajectory: str = "demo"
    profile: ProfileConfig = field(default_factory=ProfileConfig)
    base: str = "reference"  # reference | can
    world: WorldConfig = field(default_factory=WorldConfig)
    can: CanConfig = field(default_factory=lambda: CanConfig(interface="remote"))
    wheels: WheelAxes = field(default_factory=WheelAxes)
    #: The user stands until these services of the robot are alive (their liveliness tokens), as a
    #: user waits beside a rollator until it is ready, at most `wait_timeout_s`...
    wait_for: list[str] = field(default_factory=list)
    wait_timeout_s: float = 60.0
    #: ... then stands this long more before walking (the drive arms, the tracker acquires).
    start_delay_s: float = 2.0
    #: ... then sets off, reaching the recorded pace over this long (recorded tracks start mid-stride;
    #: a rollator user pushes off gently: peak acceleration 1.5 v / ramp, 0.3 m/s^2 at 1 m/s).
    start_ramp_s: float = 5.0
    #: Real-time factor: 1.0 plays the walk at the laser's own rate.
    rate: float = 1.0
    #: At the end of the walk: "exit" (exit 0), "loop" (start it again; base "reference" only: the
    #: user restarts at the walk's start, where a driven base is not), or "hold": the user stands
    #: where the walk ended (the truth says `walk_ended`) and the base stays simulated until the
    #: system is stopped, so that `hilo drive` ramps down and disarms emulated axes that are still
    #: there, as on the robot (`hilo demo` stops the launch when it sees the walk end).
    at_end: str = "exit"


class TrajectoryError(ValueError):
    """A trajectory setting that names no walk, or a file that holds none: a configuration error."""


def load_user(
    spec: str, profile: ProfileConfig, start_ramp_s: float = 0.0, period_s: float = LASER_PERIOD_S
) -> UserMotion:
    """The user of `spec` on the grid of `period_s` (the laser's scan time: the world plays one sample
    per scan)."""
    from hilo.data import recordings

    if spec == "demo":
        walk = to_grid(recordings.load_demo_walk(), period_s)
        return user_from_trajectory(start_from_standstill(walk, start_ramp_s), profile=profile)
    kind, _, arg = spec.partition(":")
    if kind == "walking":
        from hilo.data import c3d, walking
        from hilo.data.paths import data_path

        for path in c3d.trial_files():
            csv_name = c3d.pelvis_csv_name(path)
            if arg not in (path.stem, path.name, csv_name):
                continue
            trial = c3d.load_trial(path)
            if profile.name == "normal" and trial.has_legs:
                return user_from_leg_trial(c3d.resample_legs(trial, period_s=period_s))
            # a profile transforms the pelvis path, with legs from the gait model (as for ETH/UCY)
            pelvis = data_path(*walking.PELVIS_DIR, f"{csv_name}.csv")  # DataNotFound if absent
            # resampled onto the scan grid as every evaluation does (its native 100-240 Hz samples, one
            # per scan, had the user walk 1.4-6.7 times too slowly)
            pelvis_traj = walking.load_pelvis(pelvis, resampled=True, period_s=period_s)
            traj = start_from_standstill(pelvis_traj, start_ramp_s)
            return user_from_trajectory(traj, profile=profile)
        raise TrajectoryError(f"no walking trial named {arg!r} (a C3D stem or a pelvis CSV name)")
    if kind == "csv":
        # on the scan grid, with velocities (a t,x,y file has none; one at another rate played one
        # sample per scan at the wrong speed)
        try:  # rows np.loadtxt cannot read, too few, stamps not increasing: the file's fault
            rows = recordings.load_demo_walk(arg)
            if rows.xy.ndim != 2 or rows.xy.shape[1] != 2:
                raise ValueError(f"{rows.xy.shape[1] if rows.xy.ndim == 2 else 0} position columns")
            walk = to_grid(rows, period_s)
        except (ValueError, IndexError) as e:
            raise TrajectoryError(f"{arg}: not a t,x,y[,vx,vy] CSV ({e})") from None
        return user_from_trajectory(start_from_standstill(walk, start_ramp_s), profile=profile)
    raise TrajectoryError(f"trajectory {spec!r}: expected demo, walking:<trial> or csv:<path>")


class WheelBase:
    """The base driven by two emulated ODrive axes on the CAN bus: pose from the wheels' turning."""

    def __init__(self, cfg: SimWalkerConfig, start_pose):
        from hilo.canbus.interfaces import open_bus
        from hilo.canbus.odrive_emulator import EmulatorRunner, ODriveAxisConfig, ODriveEmulator

        w = cfg.wheels
        self.cfg = w
        self.emulator = ODriveEmulator(
            [ODriveAxisConfig(node_id=w.left_node), ODriveAxisConfig(node_id=w.right_node)]
        )
        self.bus = open_bus(cfg.can)
        self.runner = EmulatorRunner(self.emulator, self.bus)
        self.runner.start()
        self.pose = np.array(start_pose, dtype=float)
        self._last = self._wheel_angles()
        self.v = self.w = 0.0

    def _wheel_angles(self) -> tuple[float, float]:
        with self.runner.lock:
            left = self.emulator.axis(self.cfg.left_node).pos_rad
            right = self.emulator.axis(self.cfg.right_node).pos_rad * self.cfg.right_direction
        return left, right

    def update(self, dt: float) -> np.ndarray:
        left, right = self._wheel_angles()
        dl = (left - self._last[0]) * self.cfg.geometry.wheel_radius_m
        dr = (right - self._last[1]) * self.cfg.geometry.wheel_radius_m
        self._last = (left, right)
        ds, dth = 0.5 * (dl + dr), (dr - dl) / self.cfg.geometry.track_width_m
        th = self.pose[2]
        self.pose += [ds * math.cos(th + 0.5 * dth), ds * math.sin(th + 0.5 * dth), dth]
        self.pose[2] = (self.pose[2] + math.pi) % (2 * math.pi) - math.pi
        self.v, self.w = ds / dt, dth / dt
        return self.pose

    def close(self) -> None:
        from hilo.canbus.interfaces import BUS_ERRORS

        self.runner.stop()
        try:
            self.bus.shutdown()
        except BUS_ERRORS as e:  # the CAN server went first
            log.debug("CAN bus shutdown: %s", e)


class SimWalker(Service):
    """The walker's world: laser scans, ODrive wheel axes on CAN, ground truth."""

    name = "sim"
    config_type = SimWalkerConfig
    cli_options = {"base": "base", "trajectory": "trajectory"}

    def start(self) -> None:
        c: SimWalkerConfig = self.config
        if c.base not in ("reference", "can"):
            raise BadConfiguration(self.name, f"base must be reference or can, got {c.base!r}")
        if c.at_end not in AT_END:
            raise BadConfiguration(self.name, f"at_end must be one of {', '.join(AT_END)}, got {c.at_end!r}")
        if c.at_end == "loop" and c.base == "can":
            # the loop restarts the user at the walk's start; a base that moves only as drive commands
            # it stays where the walk ended (9.5 m away on the demo walk, beyond the laser's range)
            raise BadConfiguration(
                self.name, 'at_end = "loop" needs base = "reference": with base = "can" the user would '
                'restart the walk far from the robot (use at_end = "hold" or "exit")',
            )  # fmt: skip
        try:
            self.user = load_user(c.trajectory, c.profile, c.start_ramp_s, c.world.laser.scan_time_s)
        except (TrajectoryError, FileNotFoundError) as e:  # named wrong, a file absent or unreadable
            # (only these: a ValueError from inside the profiles or the gait is a bug, with its traceback)
            raise BadConfiguration(self.name, f"trajectory {c.trajectory!r}: {e}") from None
        if not on_grid(self.user.t, c.world.laser.scan_time_s):
            # the world plays one sample per scan: any other period plays the walk at the wrong speed
            dt = float(np.median(np.diff(self.user.t)))
            raise BadConfiguration(
                self.name,
                f"trajectory {c.trajectory!r} is sampled every {dt * 1e3:.1f} ms, the laser scans every "
                f"{c.world.laser.scan_time_s * 1e3:.1f} ms (world.laser.scan_time_s): they must agree",
            )
        self.world = WalkerWorld(
            self.user, base="reference" if c.base == "reference" else "external", cfg=c.world
        )
        self.geometry = c.world.laser.geometry()
        self.tick_period_s = c.world.laser.scan_time_s / c.rate
        self.scan_pub = self.bus.publisher(self.key(keys.SCAN), frame_id="laser")
        self.truth_pub = self.bus.publisher(keys.truth(c.robot, "world"), frame_id="world")
        self.wheels = WheelBase(c, self.world.ref.pose[0]) if c.base == "can" else None
        self.t_start = time.monotonic()
        self._waiting = bool(c.wait_for)
        self._wait_keys = {keys.alive(c.robot, name) for name in c.wait_for}
        self._alive: set[str] = set()
        if self._waiting:
            self.bus.watch_alive(keys.alive_all(c.robot), self._on_alive)
            log.info("the user waits for %s", ", ".join(c.wait_for))
        self.passes = 0
        self._ended_logged = False
        log.info(
            "user %s (%s, %.1f s, legs from %s), base %s, %d beams every %.0f ms",
            self.user.source, c.profile.name, self.user.t[-1] - self.user.t[0], self.user.legs_from,
            c.base, self.geometry["n_beams"], self.tick_period_s * 1e3,
        )  # fmt: skip

    def _on_alive(self, key: str, alive: bool) -> None:
        (self._alive.add if alive else self._alive.discard)(key)

    def tick(self, now: float) -> None:
        c: SimWalkerConfig = self.config
        if self._waiting:
            ready = self._wait_keys <= self._alive
            if ready or now - self.t_start > c.wait_timeout_s:
                if not ready:
                    log.warning(
                        "still waiting for %s: the user sets off anyway",
                        sorted(self._wait_keys - self._alive),
                    )
                self._waiting = False
                self.t_start = now  # the start delay runs from here
        standing = self._waiting or now - self.t_start < c.start_delay_s
        pose = self.wheels.update(self.tick_period_s) if self.wheels is not None else None
        ended = self.world.done
        if ended and c.at_end == "exit":
            log.info("the walk has ended")
            self.request_stop()
            return
        if ended and c.at_end == "loop":
            self.world.reset()
            self.passes += 1
            ended = False
        if ended and not self._ended_logged:
            log.info("the walk has ended: the user stands there until the system stops")
            self._ended_logged = True
        world, pose = self.world, tuple(pose) if pose is not None else None
        if standing or ended:  # the user stands (at the start, or where the walk ended): no advancing
            k = world.k
            world.k = min(k, world.n_ticks - 1)
            tick = world.step(pose=pose)
            world.k = k
        else:
            tick = world.step(pose=pose)
        stamp = m.now_ns()
        self.scan_pub.put(scan_message(self.geometry, tick.scan.ranges), source_stamp_ns=stamp)
        truth = truth_message(tick, world, self.user.source, c.profile.name, standing or ended)
        truth.walk_ended = ended
        self.truth_pub.put(truth, source_stamp_ns=stamp)

    def health_state(self) -> tuple[int, str]:
        w = self.world
        ended = ", walk ended" if w.done else ""
        return (
            m.health_pb2.SERVICE_STATE_OK,
            f"tick {min(w.k, w.n_ticks)}/{w.n_ticks}, pass {self.passes}{ended}",
        )

    def stop(self) -> None:
        if getattr(self, "wheels", None) is not None:
            self.wheels.close()


def main(argv: list[str] | None = None) -> int:
    return run(SimWalker, argv)


if __name__ == "__main__":
    sys.exit(main())
