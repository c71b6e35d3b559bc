"""The walker's planner: the paper's random-shooting MPC whose samples come from the policy, and its
baselines, as pure objects (no bus): `Planner.plan(...)` takes the robot pose, the human forecast and
the coupling forecast and returns a command.

Frames: everything is given in one frame (the odometry frame). The policy sees the predicted human
states in the robot frame (paper, Sec. V-B). The goal of step tau is p^H_tau + x^d_tau with
x^d = l (cos(psi + phi), sin(psi + phi)): the coupling (separation l, bearing phi) is the rollator's
position seen from the user's CoM relative to the walking direction psi, as the reference rollator
defines it (`walker_world.reference`).

Cost of eq. (1), read as tracking of the goal: 1/2 sum_tau (x^R_tau - g_tau)^T C (x^R_tau - g_tau)
over the T predicted positions. (The paper's literal form 1/2 x^T C x + c^T x with c = -g has its
minimum at C^-1 g, which is the goal only for C = I; the tracking form keeps the goal for any C.)

Modes, named so in every table:
- `policy_mpc`: N_s samples from the policy (MC dropout + exploration noise, noise on the robot
  state), unicycle rollouts, cheapest first action. Optional additions (PlannerConfig, each off by
  default, so the defaults are the paper's rule): the policy's noise-free mean and the last plan
  shifted among the candidates, an MPPI-style softmin over the costs instead of the cheapest
  sample, a terminal weight (optionally on the last error projected ahead at the speed mismatch),
  a corridor on the heading error, the base's acceleration limits in the rollouts, a command low-pass;
- `imitation`: the policy's mean output (dropout off), no MPC;
- `mpc`: no policy: random shooting around the last action (random walks in (v, w));
- `kinematic`: a formation controller on distance and bearing errors (see `formation_control`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from hilo.algorithms.unicycle import rollout
from hilo.models.policy import FollowPolicy

MODES = ("policy_mpc", "imitation", "mpc", "kinematic")


@dataclass
class KinematicGains:
    #: Tuned on training trials only, by the grid search of `hilo eval following --tune-kinematic`.
    k_separation: float = 1.5  # 1/s: forward speed per metre of separation error
    k_heading: float = 2.0  # 1/s: turn rate per radian of heading error
    k_bearing: float = 0.0  # rad/s per radian of bearing error (tuned: 0 of {0, 1, 2})


@dataclass
class PlannerConfig:
    mode: str = "policy_mpc"
    n_samples: int = 50  # N_s, the paper's choice
    horizon: int = 10  # T, the paper's choice (0.28 s at the laser rate)
    dt_s: float = 0.028  # one laser period
    #: Exploration noise added to the policy's samples (the paper widens the sample distribution).
    explore_v_std: float = 0.05  # m/s
    explore_w_std: float = 0.15  # rad/s
    #: ... and as one offset per sequence: white per-step noise averages out over the T steps and
    #: barely moves a rollout's end point, so without it the MPC cannot undo a biased policy.
    explore_v_offset_std: float = 0.15  # m/s
    explore_w_offset_std: float = 0.3  # rad/s
    #: White noise on the estimated robot state (the paper: localisation errors, drift).
    state_noise_xy_std: float = 0.01  # m
    state_noise_theta_std: float = 0.02  # rad
    #: The policy samples from the noisy states too (the paper's Algorithm 1: u ~ f(x^R_t, x^H) with the
    #: noise on x^R_t), each sample seeing the user from its own noisy pose; off: the noise moves only
    #: the rollouts' starts, the policy sees the estimated pose. Measured on tune_mpc's training walks
    #: (every profile, seed 0): mean ratio to the better baseline 0.833 on, 0.837 off, 12 of 32 cells
    #: lost either way: a tie, so off stays (the deployed behaviour).
    state_noise_to_policy: bool = False
    #: Random shooting of the `mpc` mode: per-step random-walk increments around the last action.
    shooting_v_std: float = 0.08  # m/s per step
    shooting_w_std: float = 0.2  # rad/s per step
    cost_x: float = 1.0  # diag(C): the paper gives no values; equal weights on both axes
    cost_y: float = 1.0
    #: Extra weight on the position error's component along the walking direction: the separation
    #: kept ahead of the user, which the kinematic baseline regulates directly, against the sideways
    #: error. 0: the isotropic C above.
    cost_along: float = 0.0
    #: Extra weight on the last step's position error (a terminal cost; 0: eq. (1) as written). Under
    #: the base's acceleration limits the samples' positions differ mostly at the end of the horizon.
    cost_terminal: float = 0.0
    #: With a terminal weight: the last step's error projected this far ahead (s) at the rollout's and
    #: the forecast's last velocities, err_T + tau (v_R,T - v_H,T). The 0.28 s horizon ends long before
    #: a speed mismatch has moved the robot far, so without it a sample that ends at the goal but
    #: slower than the user costs as little as one that keeps pace (0: the error itself).
    cost_lookahead_s: float = 0.0
    #: Weights on the change of action from step to step, the first from the action now applied:
    #: without them the cheapest sample's first action jumps with the exploration noise from tick to
    #: tick (measured live: v between 0.2 and 1.2 m/s on consecutive ticks). Added to eq. (1).
    cost_dv: float = 0.1  # per (m/s)^2
    cost_dw: float = 0.01  # per (rad/s)^2
    #: Weight on the heading error to the reference rollator's heading (walking direction + bearing):
    #: the position cost alone cannot tell turn rates apart while the user stands (v = 0), and the
    #: sampled w then makes the robot spin in place in front of them. Added to eq. (1).
    cost_heading: float = 0.05  # per rad^2
    #: A corridor on that heading error (rad; 0: none), beyond which each step costs
    #: heading_limit_weight per rad^2: the rollator keeps facing the way its user walks. Without it,
    #: a robot that overshot a user who froze (it brakes within its limit, the user stops dead) has
    #: its goal behind it, and the cheapest way there for a forward-only unicycle is to turn round:
    #: measured on a training track (ETH/UCY students001 ped 361, freezing), it turned 1.7 rad away
    #: while the user stood, spun back at 1.2 rad/s when they set off, drove out of the laser's view
    #: and lost them for half the walk (position RMSE 3.6 m).
    heading_limit_rad: float = 0.0
    heading_limit_weight: float = 100.0  # per rad^2 beyond the limit, per step: stiff
    #: Candidates besides the paper's noisy samples (policy_mpc). `include_mean`: sample 0 is the
    #: policy's mean output (dropout off, no noise), so a noise-free candidate is always on offer.
    include_mean: bool = False
    #: `include_stop`: the last sample commands (0, 0) throughout, which the rollouts ramp at the base's
    #: limits: stopping where it is, facing as it does, is always on offer, whatever the policy's samples
    #: (all of them turning, when the user stands behind a robot that overshot).
    include_stop: bool = False
    #: `warm_start`: sample 1 is the previous tick's plan shifted by one step (last step held), the
    #: usual receding-horizon incumbent: the plan changes only when a sample beats it. (Off: no gain
    #: measured on training walks, with or without the softmin.)
    warm_start: bool = False
    #: Selection: 0 picks the cheapest sample (the paper). > 0: MPPI-style softmin, the action is the
    #: average of the samples weighted exp(-(J - J_min) / temperature) (cost units): one noisy
    #: sample's first action no longer decides the command alone.
    temperature: float = 0.0
    #: First-order low-pass on the command (time constant, s; 0 off): the exploration noise in the
    #: chosen first action reaches the base as jitter the reference rollator does not have. (Off:
    #: tau 0.1 s was worse in position, v and separation on training walks; the base ramps anyway.)
    cmd_filter_tau_s: float = 0.0
    #: The same on policy_mpc's turn rate alone (0: w as cmd_filter_tau_s). The reference rollator turns
    #: with the user's low-passed walking direction; the turn rates of the policy's samples, and the
    #: MPC's pick among them, carry the forecasts' noise (off: deploy/sim/planner.toml says what it
    #: scored, and that the live chain wove with it). Not the `mpc` baseline's: its random walks around
    #: the last action are smooth by construction, and lagged they lost users in ETH/UCY's turns
    #: (Table II, 3 seeds: position RMSE 1.008 m against 0.335 m).
    cmd_filter_w_tau_s: float = 0.0
    #: The base's acceleration limits in the rollouts (0: off, the paper's bare unicycle). The base
    #: ramps every command at these limits, so a rollout that jumps to its commanded speed predicts a
    #: position the robot cannot reach in the 0.28 s horizon; with them the MPC sees the ramp.
    accel_v_mps2: float = 0.0
    accel_w_radps2: float = 0.0
    #: Braking limit (|v| falling; 0: accel_v_mps2 both ways). `hilo drive` brakes more gently than it
    #: sets off (DriveLimits: 0.8 up, 0.5 down): a rollout that brakes at 0.8 predicts the robot back
    #: in place sooner than it gets there, and the next ticks brake on, too late and too long.
    decel_v_mps2: float = 0.0
    #: The base's response in the rollouts, as the stepped evaluation's base has it (BaseConfig's
    #: cmd_delay_s and response_tau_s; 0: off): the command still in effect runs the first
    #: response_delay_s of the first step, and the velocity follows the limited setpoint through a
    #: first-order lag, from the measured (v, w). Live, commands reach the wheels 25 ms after their
    #: scan and the velocity lags them by 35 ms (eval_following.LIVE_CMD_DELAY_S, LIVE_RESPONSE_TAU_S).
    response_delay_s: float = 0.0
    response_tau_s: float = 0.0
    v_min: float = 0.0  # m/s: a rollator in front of its user does not back into them
    v_max: float = 1.5  # m/s: the walking users of the real data reach 1.2-1.6 m/s
    w_max: float = 1.2  # rad/s
    #: Below this forecast speed the walking direction is held (standing user).
    min_walk_speed_mps: float = 0.1
    #: The walking direction of the goal and the heading cost: 0 takes each forecast step's own
    #: velocity direction; > 0 the direction of the forecast's first velocity low-passed over ticks
    #: (first order, this time constant, s), held over the horizon: the pelvis sways sideways once per
    #: stride, and the reference rollator follows the progression, not the sway. Off: on the
    #: `--tune-mpc` subset (seed 0, 2026-12-21, AMD EPYC) policy_mpc's pooled position / v / w /
    #: separation went from 0.199 / 0.155 / 0.269 / 0.110 to 0.207 / 0.156 / 0.258 / 0.115 at 0.5 s and
    #: 0.228 / 0.156 / 0.245 / 0.128 at 1 s: smoother turns, later ones (the lag in the ETH/UCY tracks'
    #: turns). The kinematic law's w fell from 0.175 to 0.146 / 0.117 rad/s, but it lost more users
    #: (position 1.78 -> 1.92 / 2.32 m).
    walk_dir_tau_s: float = 0.0
    #: The policy's input without the pelvis's sway (`SwayFilter`; 0 off): the line the user progresses
    #: along, low-passed across with this time constant (s); with sway_phase_bins > 0 the sway is the
    #: user's offset from it averaged per gait-phase bin (sway_phase_gain per visit), so that a turn
    #: passes without the low pass's lag. Imitation and policy_mpc's samples see the filtered states;
    #: the goal and the heading cost keep the forecast (the reference rollator moves with the user's
    #: sway; it does not turn with it). Off. Measured 2026-12-24 (AMD EPYC): on the `--tune-mpc`
    #: subset (seed 0) against the deployed settings' 1.033, the low pass at 0.3 / 0.8 / 1.5 s 1.021 /
    #: 1.040 / 1.121 (w falls, position rises with the lag in turns), the phase template at 0.3 / 0.5
    #: / 1.0 s 1.004 / 1.000 / 1.026 (0.996 with 8 bins, 0.997 at gain 0.4), and with the goal from the
    #: filtered states too 1.045 (low pass 0.3) and 1.024 (template 0.5). On the held-out walks
    #: (Table II, 3 seeds) neither holds up: the low pass at 0.3 s lost 6 + 5 per-profile cells (walking,
    #: ETH/UCY; pooled walking 0.261 / 0.223 / 0.269 / 0.168, ETH/UCY 0.289 / 0.212 / 0.260 / 0.233),
    #: the template at 0.5 s 10 + 6 (0.266 / 0.226 / 0.287 / 0.175; 0.278 / 0.211 / 0.281 / 0.226),
    #: against 8 + 4 off: policy_mpc's turn rate improves, and imitation, which the filter helps as
    #: much, gains cells against it.
    sway_filter_tau_s: float = 0.0
    sway_phase_bins: int = 0
    sway_phase_gain: float = 0.2
    seed: int = 0
    kinematic: KinematicGains = field(default_factory=KinematicGains)


@dataclass
class PlanResult:
    v: float
    w: float
    mode: str
    goal: np.ndarray  # (T, 2)
    sequences: np.ndarray | None = None  # (N, T, 2) candidate velocity sequences
    trajectories: np.ndarray | None = None  # (N, T, 3) predicted robot poses
    costs: np.ndarray | None = None  # (N,)
    chosen: int = 0  # the cheapest sample
    weights: np.ndarray | None = None  # (N,) the samples' weights in the action (softmin), sum 1
    executed_trajectory: np.ndarray | None = None  # (T, 3) the rollout of the plan that runs
    executed_cost: float | None = None  # its cost (the cheapest sample's without the softmin)
    tick_ms: float = 0.0


def walking_direction(states: np.ndarray, fallback: float, min_speed: float) -> np.ndarray:
    """Per forecast step, the heading of the predicted velocity; held when the user (nearly) stands."""
    psi = np.empty(len(states))
    last = fallback
    for i, (vx, vy) in enumerate(states[:, 2:4]):
        if math.hypot(vx, vy) >= min_speed:
            last = math.atan2(vy, vx)
        psi[i] = last
    return psi


def goal_positions(states: np.ndarray, coupling: np.ndarray, walk_dir: np.ndarray) -> np.ndarray:
    """g_tau = p^H_tau + l_tau (cos(psi_tau + phi_tau), sin(psi_tau + phi_tau)), shape (T, 2)."""
    ang = walk_dir + coupling[:, 1]
    return states[:, :2] + coupling[:, :1] * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def to_robot_frame(states: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Human states [x, y, vx, vy] (T, 4) from the odometry frame into the robot's frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rot = np.array([[c, s], [-s, c]])
    out = np.empty_like(states)
    out[:, :2] = (states[:, :2] - pose[:2]) @ rot.T
    out[:, 2:4] = states[:, 2:4] @ rot.T
    return out


def _robot_frame_batch(states: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """`to_robot_frame` for N poses at once: states (T, 4), poses (N, 3) -> (N, T, 4)."""
    c, s = torch.cos(poses[:, 2])[:, None], torch.sin(poses[:, 2])[:, None]
    dx, dy = states[None, :, 0] - poses[:, 0:1], states[None, :, 1] - poses[:, 1:2]
    vx, vy = states[None, :, 2], states[None, :, 3]
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, c * vx + s * vy, -s * vx + c * vy], dim=-1)


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def formation_control(
    pose: np.ndarray, human: np.ndarray, walk_dir: float, coupling: np.ndarray, gains: KinematicGains
) -> tuple[float, float]:
    """The kinematic baseline, a leader-follower formation law on separation and bearing errors in
    the spirit of the paper's [13]:

        v = s_H cos(theta_R - psi) + k_l (l_d - l)
        w = k_theta wrap(psi + phi_d - theta_R) - k_phi wrap(phi - phi_d)

    with l, phi the actual separation and bearing of the robot from the user (relative to the
    walking direction psi), l_d, phi_d the desired ones, s_H the user's speed: feed-forward of the
    user's speed, separation corrected along the robot's heading, heading turned to the walking
    direction, bearing error steered away while moving."""
    d = pose[:2] - human[:2]
    sep = float(np.hypot(*d))
    bearing = float(wrap(math.atan2(d[1], d[0]) - walk_dir))
    speed = float(np.hypot(human[2], human[3]))
    l_d, phi_d = float(coupling[0]), float(coupling[1])
    v = speed * math.cos(pose[2] - walk_dir) + gains.k_separation * (l_d - sep)
    w = gains.k_heading * float(wrap(walk_dir + phi_d - pose[2])) - gains.k_bearing * float(
        wrap(bearing - phi_d)
    )
    return v, w


class SwayFilter:
    """The user's forecast states without the pelvis's sideways sway, for the policy's input.

    The progression line: a point that follows the user's position at once along the user's low-passed
    velocity (time constant tau_s) and through the same low pass across it. That direction carries
    the low-passed sway velocity, so the line follows more of the sway than a first-order low pass
    would: it passes 0.62 of a 0.9 Hz sway at tau_s 0.5 s and 0.27 at 2 s (against 0.33 and 0.09;
    measured on the test's walk). With phase_bins = 0 the user's offset across that line (and the
    velocity's) is the sway. With phase_bins > 0 the sway is that offset's mean at the gait phase
    (rad, 0 at the left heel strike): a running average per phase bin (gain per visit), less its mean
    over the stride, so what is not locked to the gait (a turn, which offsets every phase alike)
    passes without the low pass's lag. Standing (low-passed speed under min_speed) or without a gait
    phase, the states pass unchanged. The same offset is taken off all T states: the sway at the
    forecast's start."""

    def __init__(self, tau_s: float, phase_bins: int, gain: float, dt_s: float, min_speed: float):
        self.tau_s, self.bins, self.gain, self.dt_s, self.min_speed = tau_s, phase_bins, gain, dt_s, min_speed
        self._point: np.ndarray | None = None
        self._velocity: np.ndarray | None = None
        self._template = np.zeros((max(phase_bins, 1), 2))  # per phase bin: offset (m), velocity (m/s)

    def update(self, states: np.ndarray, gait_phase: float | None = None) -> np.ndarray:
        """states (T, 4) [x, y, vx, vy], one call per forecast tick (dt_s apart)."""
        if self.tau_s <= 0:
            return states
        p, v = states[0, :2], states[0, 2:4]
        if self._point is None:
            self._point, self._velocity = p.copy(), v.copy()
            return states
        a = 1.0 - math.exp(-self.dt_s / self.tau_s)
        self._velocity = self._velocity + a * (v - self._velocity)
        speed = math.hypot(*self._velocity)
        if speed < self.min_speed:
            self._point = p.copy()
            return states
        along = self._velocity / speed
        across = np.array([-along[1], along[0]])
        # along the progression the point is the user's position; across it, the low pass
        self._point = p - (1.0 - a) * ((p - self._point) @ across) * across
        offset = np.array([(p - self._point) @ across, (v - self._velocity) @ across])
        if self.bins > 0:
            if gait_phase is None or not math.isfinite(gait_phase):
                return states
            b = int(gait_phase % (2 * math.pi) / (2 * math.pi) * self.bins) % self.bins
            self._template[b] += self.gain * (offset - self._template[b])
            offset = self._template[b] - self._template.mean(axis=0)
        out = states.copy()
        out[:, :2] -= offset[0] * across
        out[:, 2:4] -= offset[1] * across
        return out


class Planner:
    def __init__(self, config: PlannerConfig | None = None, policy: FollowPolicy | None = None):
        self.config = config or PlannerConfig()
        if self.config.mode not in MODES:
            raise ValueError(f"mode {self.config.mode!r} is not one of {MODES}")
        if self.config.mode in ("policy_mpc", "imitation") and policy is None:
            raise ValueError(f"mode {self.config.mode} needs a trained policy")
        self.policy = policy
        self.gen = torch.Generator().manual_seed(self.config.seed)
        self.reset()
        self._c = torch.tensor([self.config.cost_x, self.config.cost_y])

    def set_policy(self, policy: FollowPolicy) -> None:
        """Swap weights between two ticks (the planner calls plan() from one thread)."""
        policy.eval()
        self.policy = policy

    def reset(self) -> None:
        self.last_action = np.zeros(2)
        self._prev_plan: torch.Tensor | None = None  # (T, 2) the last tick's plan, for warm_start
        self._walk_v: np.ndarray | None = None  # the low-passed user velocity (walk_dir_tau_s)
        self._walk_dir: float | None = None
        c = self.config
        self._sway = SwayFilter(
            c.sway_filter_tau_s, c.sway_phase_bins, c.sway_phase_gain, c.dt_s, c.min_walk_speed_mps
        )

    def _walking_direction(self, states: np.ndarray, fallback: float) -> np.ndarray:
        c = self.config
        if c.walk_dir_tau_s <= 0:
            return walking_direction(states, fallback, c.min_walk_speed_mps)
        v = states[0, 2:4]
        if self._walk_v is None:
            self._walk_v = v.copy()
        else:
            self._walk_v = self._walk_v + (1.0 - math.exp(-c.dt_s / c.walk_dir_tau_s)) * (v - self._walk_v)
        if math.hypot(*self._walk_v) >= c.min_walk_speed_mps:
            self._walk_dir = math.atan2(self._walk_v[1], self._walk_v[0])
        return np.full(len(states), fallback if self._walk_dir is None else self._walk_dir)

    def _clamp(self, u: torch.Tensor) -> torch.Tensor:
        c = self.config
        return torch.stack([u[..., 0].clamp(c.v_min, c.v_max), u[..., 1].clamp(-c.w_max, c.w_max)], dim=-1)

    def _realised(self, u: torch.Tensor, vw: np.ndarray) -> torch.Tensor:
        """The base's velocities over each step under `u` (N, T, 2) from `vw`: the setpoints the accel
        limits let it reach, through its response. With `response_delay_s` the first step's setpoint is
        the last command (as sent, unlimited) for that part of the step and u's limited first for the
        rest; with `response_tau_s` the velocity lags the setpoints.

        That first step is not the stepped base's (which moves its setpoint towards the last command
        under the limits, from where the drive's setpoint was): two models that follow it were measured
        and lost (2026-12-24, 3 seeds). The limits through the delay from the measured vw: Table II
        walking 0.274 / 0.230 / 0.296 / 0.186 with 12 per-profile cells lost, against 0.263 / 0.225 /
        0.306 / 0.173 and 8 with this one (ETH/UCY 0.268 / 0.205 / 0.316 / 0.212 and 4, against 0.272 /
        0.208 / 0.316 / 0.218 and 4); that and the drive's setpoint carried between ticks from the
        planner's own commands: walking 0.275 / 0.228 / 0.296 / 0.188, 11 lost, ETH/UCY 0.270 / 0.206 /
        0.311 / 0.217, 5 lost, and on the `--tune-mpc` training subset (seed 0) 1.071 against this one's
        1.033 (ETH/UCY's training tracks 1.030 against 0.945)."""
        c = self.config
        sp = self._limited(u, vw)
        if c.response_delay_s > 0:  # the first step: the command in effect until the new one arrives
            f = min(c.response_delay_s, c.dt_s) / c.dt_s
            sp = sp.clone()
            sp[:, 0] = f * torch.as_tensor(self.last_action, dtype=sp.dtype) + (1.0 - f) * sp[:, 0]
        return self._lagged(sp, vw)

    def _lagged(self, sp: torch.Tensor, vw: np.ndarray) -> torch.Tensor:
        """The velocity through a first-order lag (`response_tau_s`) of the setpoints sp (N, T, 2), from
        vw: per step its mean over the step, which the rollout integrates."""
        c = self.config
        if c.response_tau_s <= 0:
            return sp
        dt = c.dt_s
        decay = math.exp(-dt / c.response_tau_s)
        mean_gain = c.response_tau_s / dt * (1.0 - decay)  # the step's mean of an exponential approach
        y = torch.as_tensor(vw, dtype=sp.dtype).expand(sp.shape[0], 2)
        out = []
        for k in range(sp.shape[1]):  # over the T steps, never over samples
            target = sp[:, k]
            out.append(target + (y - target) * mean_gain)
            y = target + (y - target) * decay
        return torch.stack(out, dim=1)

    def _limited(self, u: torch.Tensor, vw: np.ndarray) -> torch.Tensor:
        """The velocities the base reaches under `u` (N, T, 2) from `vw` within the accel limits."""
        c = self.config
        if c.accel_v_mps2 <= 0 and c.accel_w_radps2 <= 0:
            return u
        dt = c.dt_s
        inf = float("inf")
        step = torch.tensor(
            [c.accel_v_mps2 * dt if c.accel_v_mps2 > 0 else inf,
             c.accel_w_radps2 * dt if c.accel_w_radps2 > 0 else inf]
        )  # fmt: skip
        cur = torch.as_tensor(vw, dtype=torch.float32).expand(u.shape[0], 2)
        out = []
        if c.decel_v_mps2 <= 0:
            for k in range(u.shape[1]):  # over the T steps, never over samples
                cur = cur + (u[:, k] - cur).clamp(-step, step)
                out.append(cur)
            return torch.stack(out, dim=1)
        up_v, down_v = float(step[0]), c.decel_v_mps2 * dt
        if c.v_min >= 0 and vw[0] >= 0:
            # forward only (u is clamped to v_min): braking is v falling, and no step crosses zero
            up, down = torch.tensor([up_v, float(step[1])]), torch.tensor([down_v, float(step[1])])
            for k in range(u.shape[1]):
                cur = torch.clamp(u[:, k], min=cur - down, max=cur + up)
                out.append(cur)
            return torch.stack(out, dim=1)
        v, w = cur[:, 0], cur[:, 1]
        for k in range(u.shape[1]):
            dv = u[:, k, 0] - v
            braking = v * dv < 0  # |v| falls: the drive's deceleration limit, and no sign change in one step
            lim = torch.where(braking, torch.full_like(v, down_v), torch.full_like(v, up_v))
            nv = v + torch.maximum(torch.minimum(dv, lim), -lim)
            v = torch.where(braking & (nv * v < 0), torch.zeros_like(nv), nv)
            w = w + (u[:, k, 1] - w).clamp(-float(step[1]), float(step[1]))
            out.append(torch.stack([v, w], dim=-1))
        return torch.stack(out, dim=1)

    def _noisy_starts(self, pose: np.ndarray, n: int) -> torch.Tensor:
        """n copies of the estimated robot pose with the paper's white noise (localisation errors)."""
        c = self.config
        p0 = torch.as_tensor(pose, dtype=torch.float32).expand(n, 3).clone()
        p0[:, :2] += torch.randn(n, 2, generator=self.gen) * c.state_noise_xy_std
        p0[:, 2] += torch.randn(n, generator=self.gen) * c.state_noise_theta_std
        return p0

    def _policy_samples(self, states: np.ndarray, pose: np.ndarray, n: int):
        """(u (n, T, 2) MC-dropout samples of the policy, their noisy start poses or None). With
        state_noise_to_policy each sample sees the user from its own noisy robot state, which its
        rollout then starts from; otherwise all see the estimated pose and the starts come later."""
        c = self.config
        if not c.state_noise_to_policy:
            x = torch.as_tensor(to_robot_frame(states, pose), dtype=torch.float32)
            return self.policy.sample(x, n, include_mean=c.include_mean), None
        p0 = self._noisy_starts(pose, n)
        x = _robot_frame_batch(torch.as_tensor(states, dtype=torch.float32), p0)
        with torch.inference_mode():  # as FollowPolicy.sample
            return self.policy.forward(x, mc_dropout=True, keep_first=c.include_mean), p0

    def _costs(self, traj, u, goal, walk, coupling, states) -> torch.Tensor:
        """Eq. (1) with hilo's added terms (see PlannerConfig) for rollouts traj (N, T, 3) of u (N, T, 2)."""
        c = self.config
        T = traj.shape[1]
        n = traj.shape[0]
        err = traj[..., :2] - torch.as_tensor(goal, dtype=torch.float32)
        costs = 0.5 * (err.square() * self._c).sum(dim=(1, 2))
        if c.cost_along > 0:
            along = torch.as_tensor(np.stack([np.cos(walk), np.sin(walk)], axis=-1), dtype=torch.float32)
            costs = costs + 0.5 * c.cost_along * (err * along).sum(dim=-1).square().sum(dim=1)
        if c.cost_terminal > 0:
            end = err[:, -1]
            if c.cost_lookahead_s > 0 and T >= 2:
                v_robot = (traj[:, -1, :2] - traj[:, -2, :2]) / c.dt_s
                v_user = torch.as_tensor(states[-1, 2:4], dtype=torch.float32)
                end = end + c.cost_lookahead_s * (v_robot - v_user)
            costs = costs + 0.5 * c.cost_terminal * (end.square() * self._c).sum(dim=1)
        if c.cost_heading > 0 or c.heading_limit_rad > 0:
            want = torch.as_tensor(walk + coupling[:, 1], dtype=torch.float32)
            dth = torch.remainder(traj[..., 2] - want + math.pi, 2 * math.pi) - math.pi
            costs = costs + 0.5 * c.cost_heading * dth.square().sum(dim=1)
            if c.heading_limit_rad > 0:
                over = (dth.abs() - c.heading_limit_rad).clamp(min=0.0)
                costs = costs + 0.5 * c.heading_limit_weight * over.square().sum(dim=1)
        if c.cost_dv > 0 or c.cost_dw > 0:
            prev = torch.as_tensor(self.last_action, dtype=torch.float32).expand(n, 1, 2)
            du = torch.diff(torch.cat([prev, u], dim=1), dim=1)
            costs = costs + 0.5 * (du.square() * torch.tensor([c.cost_dv, c.cost_dw])).sum(dim=(1, 2))
        return costs

    def plan(
        self,
        pose: np.ndarray,
        states: np.ndarray,
        coupling: np.ndarray,
        orientation: float | None = None,
        vw: np.ndarray | None = None,
        gait_phase: float | None = None,
    ) -> PlanResult:
        """pose [x, y, theta]; states (T, 4) predicted human CoM states; coupling (T, 2) separation and
        bearing; orientation: the tracker's walking direction, used while the user stands; vw: the
        base's measured (v, w) (odometry), the start of the rollouts' ramps (default: the last
        command); gait_phase: the tracker's (rad; None or NaN unknown), for the sway filter."""
        t0 = time.perf_counter()
        c = self.config
        T = min(c.horizon, len(states))
        states, coupling = np.asarray(states[:T], float), np.asarray(coupling[:T], float)
        # the policy's view (PlannerConfig.sway_filter_tau_s): only the modes that ask the policy
        pstates = self._sway.update(states, gait_phase) if c.mode in ("policy_mpc", "imitation") else states
        fallback = orientation if orientation is not None else float(pose[2])
        walk = self._walking_direction(states, fallback)
        goal = goal_positions(states, coupling, walk)
        if c.mode == "kinematic":
            v, w = formation_control(pose, states[0], walk[0], coupling[0], c.kinematic)
            v, w = float(np.clip(v, c.v_min, c.v_max)), float(np.clip(w, -c.w_max, c.w_max))
            self.last_action = np.array([v, w])
            return PlanResult(v, w, c.mode, goal, tick_ms=(time.perf_counter() - t0) * 1e3)
        if c.mode == "imitation":
            x = torch.as_tensor(to_robot_frame(pstates, pose), dtype=torch.float32)
            with torch.inference_mode():
                u = self._clamp(self.policy(x.unsqueeze(0)))[0]
            v, w = float(u[0, 0]), float(u[0, 1])
            self.last_action = np.array([v, w])
            return PlanResult(
                v, w, c.mode, goal, sequences=u.unsqueeze(0).numpy(), tick_ms=(time.perf_counter() - t0) * 1e3
            )
        n = c.n_samples
        p0 = None
        if c.mode == "policy_mpc":
            u, p0 = self._policy_samples(pstates, pose, n)
            noise = torch.randn(n, T, 2, generator=self.gen) * torch.tensor(
                [c.explore_v_std, c.explore_w_std]
            )
            offset = torch.randn(n, 1, 2, generator=self.gen) * torch.tensor(
                [c.explore_v_offset_std, c.explore_w_offset_std]
            )
            offset[0] = 0.0  # one sample stays the policy's own
            if c.include_mean:
                noise[0] = 0.0  # ... and, with include_mean, its noise-free mean
            u = u + noise + offset
            if c.warm_start and self._prev_plan is not None and n > 1 and len(self._prev_plan) >= T:
                prev = self._prev_plan[:T]
                u[1] = torch.cat([prev[1:], prev[-1:]], dim=0)
            if c.include_stop and n > 2:
                u[-1] = 0.0
        else:  # mpc: random walks around the last action
            steps = torch.randn(n, T, 2, generator=self.gen) * torch.tensor(
                [c.shooting_v_std, c.shooting_w_std]
            )
            u = torch.as_tensor(self.last_action, dtype=torch.float32) + steps.cumsum(dim=1)
            u[0] = torch.as_tensor(self.last_action, dtype=torch.float32)  # keep the incumbent
        u = self._clamp(u)
        if p0 is None:
            p0 = self._noisy_starts(pose, n)
        start_vw = self.last_action if vw is None else np.asarray(vw)
        traj = rollout(p0, self._realised(u, start_vw), c.dt_s)
        costs = self._costs(traj, u, goal, walk, coupling, states)
        best = int(torch.argmin(costs))
        if c.temperature > 0:
            weights = torch.softmax(-(costs - costs[best]) / c.temperature, dim=0)
            plan = (weights[:, None, None] * u).sum(dim=0)
            # what runs is the blend, which no sample is: its own rollout (from the estimated pose) and cost
            p_plan = torch.as_tensor(pose, dtype=torch.float32)[None]
            exec_traj = rollout(p_plan, self._realised(plan[None], start_vw), c.dt_s)
            exec_cost = float(self._costs(exec_traj, plan[None], goal, walk, coupling, states)[0])
            exec_traj = exec_traj[0]
        else:
            weights = torch.zeros(n)
            weights[best] = 1.0
            plan = u[best]
            exec_traj, exec_cost = traj[best], float(costs[best])
        self._prev_plan = plan
        v, w = float(plan[0, 0]), float(plan[0, 1])
        if c.cmd_filter_tau_s > 0:
            a = 1.0 - math.exp(-c.dt_s / c.cmd_filter_tau_s)
            v = float(self.last_action[0] + a * (v - self.last_action[0]))
        w_tau = (
            c.cmd_filter_w_tau_s
            if c.cmd_filter_w_tau_s > 0 and c.mode == "policy_mpc"
            else c.cmd_filter_tau_s
        )
        if w_tau > 0:
            a = 1.0 - math.exp(-c.dt_s / w_tau)
            w = float(self.last_action[1] + a * (w - self.last_action[1]))
        self.last_action = np.array([v, w])
        return PlanResult(
            v,
            w,
            c.mode,
            goal,
            sequences=u.numpy(),
            trajectories=traj.numpy(),
            costs=costs.numpy(),
            chosen=best,
            weights=weights.numpy(),
            executed_trajectory=exec_traj.numpy(),
            executed_cost=exec_cost,
            tick_ms=(time.perf_counter() - t0) * 1e3,
        )
