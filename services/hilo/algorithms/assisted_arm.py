"""The assistive-PILCO paper's one-link arm with a simulated subject who drives it through EMG.

Paper (papers/assistive-pilco-emg.md, Sec. V): a one-link arm (1 kg, 1 kg m^2, 1 m, damping
0.5 N m s/rad), torque ``tau = u + K_r E_r - K_l E_l`` with K = 0.5 N m/mV, policy torque u within
+-10 N m, state ``[theta, theta_dot, E_r, E_l]`` every 0.1 s, start ``mu_0 = [0, 0, 1.5, 1.5]``,
target pi/2, EMG every 4 ms summed over 25 rectified samples (eq. 25).

Three parts, each usable alone so that a real-time process (``hilo sim joint``) can run the same
physics, subject and EMG at 250 Hz:

- :class:`ArmPhysics` integrates the arm (``step(tau, dt)``).
- :class:`SimulatedSubject` reaches for the target: a delayed visual feedback controller with an
  internal model. Its intended movement is a smooth, state-feedback reach; the torque that movement
  needs, minus the external torque it has learnt to expect from the robot (estimated from what it
  sees against what its own command should have produced), is what it still lacks, and that is
  its muscle command. It is split into agonist (E_r) and antagonist (E_l) with co-contraction that
  grows with effort, plus signal-dependent motor noise. So the EMG falls when the robot helps
  because the subject has less to do, not by decree.
- :class:`EmgSynthesizer` turns activations (fraction of MVC) into raw EMG in mV at 250 Hz with the
  texture and noise floor of real recordings (UCI lower-limb set: rectus femoris -> E_r, biceps
  femoris -> E_l).

EMG scaling (paper units). E is the eq. 25 sum of 25 rectified samples, in the paper's "mV" (its
K is in N m/mV). The subject starts a reach co-contracted at ``onset_mvc_frac`` of MVC in both
channels, which the paper's mu_0 puts at E = 1.5, so ``E_mvc = 1.5 / onset_mvc_frac``
(5.0 with the default 0.3): full activation gives E = 5.0, i.e. a mean rectified sample of
0.2 mV, and 2.5 N m per channel through K; %MVC = 100 E / E_mvc. The raw gains are calibrated
through the same causal chain (band-pass, notch, rectification) that measures E. The UCI recording
has no MVC trial: its task peak (an unloaded seated knee extension, submaximal) is taken as
``uci_task_peak_mvc_frac`` = 0.5 of MVC, and %MVC of the source is E / (task-peak E / 0.5). The
relaxed level is the recording's own: rectus femoris at rest reads 4.7 % of the task peak there
(electrode and amplifier noise), so 2.4 % MVC here, E ~ 0.12: a relaxed muscle is near zero.

EMG texture. Each carrier is the real signal divided by its own centred moving RMS over
``envelope_window`` samples, so it keeps the recording's spectrum and its fluctuation at time scales
under that window. Demodulated over 25 samples, the window E itself sums, every E window's RMS was
~1 by construction and E too steady: the window-to-window CV of E at a constant activation was
0.100 / 0.104 (E_r / E_l), below even white Gaussian noise through the same chain (0.170). Measured
(seeds 0-7, 60 s each at a = 0.3, no floor; the real recording in its upper half, each E over its
0.7 s moving mean, and the synthetic alike): the real rectus femoris 0.185, biceps femoris 0.183
(rectus femoris where it is above 4x its quiet level: 0.22);
synthetic at a window of 25 / 50 / 75 / 125 / 250 samples 0.094 / 0.157 / 0.151 / 0.179 /
0.179 (E_r) and 0.099 / 0.157 / 0.172 / 0.187 / 0.201 (E_l). 125 (0.5 s) matches the recording
best (plain CV of E 0.177 / 0.185); a longer window would carry the recording's own slow
activation changes into the carrier, which the subject's activation owns here.

Gravity (``ArmConfig.gravity``, off as in the paper). The subject's internal model holds gravity
(its command adds the gravity torque it expects as a feedforward term), but its strength is the
paper's: the strongest net torque its EMG can make is ``K_r E_mvc / (1 + cocontraction_gain K_l /
K_mean)``, 1.9 N m with the defaults (2.5 N m at full agonist activation without co-contraction),
while holding the paper's 1 kg link horizontal (centre of mass at ``com_frac`` 0.5 of 1 m) takes
4.9 N m: unassisted the arm falls, whatever the subject does, and :class:`AssistedArmEnv` warns. A
lighter link makes gravity usable: ``mass_kg`` 0.2 (0.98 N m to hold) reaches within 0.025 rad
unassisted at 41 %MVC (seed 0, 3 episodes); 0.25 (1.23 N m) ended up to 0.24 rad short.

Measured with the defaults (seeds 0-2, 5 episodes each, mean %MVC over both channels and the 30
steps): unassisted 26.0-26.8 %MVC, arm within 0.035 rad of pi/2 at 3 s; with the hand-written
assist u = the subject's intended torque at the true state, 5.4-5.7 %MVC (ratio 0.21-0.22), within
0.01 rad; a constant -1 N m against the subject raises it to ~45-46 %MVC.
"""

from __future__ import annotations

import functools
import logging
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hilo.algorithms.emg_processing import (
    PAPER_FS_HZ,
    PAPER_WINDOW,
    EmgProcessingConfig,
    EmgProcessor,
    envelope_sums,
    filter_offline,
)

log = logging.getLogger(__name__)

UCI_FILE = ("emg", "uci_lowerlimb_3Asen.txt")
UCI_FS_HZ = 1000.0
UCI_HEADER_LINES = 7
UCI_RF, UCI_BF = 0, 1  # columns: rectus femoris, biceps femoris (then vastus medialis, semitendinosus, angle)


# --------------------------------------------------------------------------------------------- config


@dataclass
class SubjectConfig:
    reaction_time_s: float = 0.0  # simple visual reaction time to the target: the reach starts late
    visual_delay_s: float = 0.12  # visuomotor feedback latency 100-150 ms, plus a monitor frame
    predict_delay: bool = True  # the subject extrapolates the seen state over its delay (forward model)
    reach_natural_freq_radps: float = 2.6  # intended reach: critically damped, at target in ~2 s of 3
    reach_damping_ratio: float = 1.0  # no overshoot intended
    reach_max_accel_radps2: float = 1.0  # caps the intended acceleration: peak agonist ~85 % MVC unassisted
    # at rest the intent starts gently and grows with speed, so acceleration ramps up from the start
    # as in real reaches (bell-shaped speed), a function of state, not of time
    reach_onset_accel_radps2: float = 1.0
    reach_onset_speed_radps: float = 0.0  # 0 disables the ramp (tried: it made assistance harder)
    inertia_model_kgm2: float = 1.0  # the subject's internal model of the arm (exact by default)
    damping_model_nms: float = 0.5
    # the robot's push is felt at the joint (force and muscle-spindle sense, spinal latency ~20 ms),
    # much sooner than the arm is seen; the subject's expected robot torque follows that feeling
    assist_sense_delay_s: float = 0.02
    assist_adapt_tau_s: float = 0.02  # how fast the expected robot torque follows what is felt
    onset_mvc_frac: float = 0.3  # co-contraction at reach onset, = paper's E0 = 1.5 (sets E_mvc)
    onset_e: float = 1.5  # paper's mu_0 for E_r, E_l
    cocontraction_gain: float = 0.3  # antagonist co-activation per unit of net command (effort-driven)
    cocontraction_rest_e: float = 0.0  # relaxed: no co-contraction left, only the electrode noise floor
    cocontraction_tau_s: float = 0.1  # pre-tension at onset relaxes within a few hundred ms
    split_smoothing_e: float = 0.02  # smooth agonist/antagonist split near zero net command
    motor_noise_frac: float = 0.08  # signal-dependent noise (sd proportional to activation)
    motor_noise_tau_s: float = 0.05  # its correlation time (low-pass, as force fluctuations are)

    @property
    def e_mvc(self) -> float:
        return self.onset_e / self.onset_mvc_frac


@dataclass
class EmgSynthConfig:
    texture: str = "auto"  # "uci": real texture (needs shared data); "gaussian": band-limited noise;
    # "auto": uci when the data is there, else gaussian with a warning
    uci_task_peak_mvc_frac: float = 0.5  # the UCI task (unloaded knee extension) is submaximal
    # texture from the upper active_frac of each channel's moving RMS: its most active part, whatever
    # its level (the UCI biceps femoris is never more than ~4x its own quiet level, so a threshold on
    # that ratio kept 1.96 s of it at 4x and 0.14 s at 5x)
    active_frac: float = 0.5
    min_carrier_s: float = 5.0  # a shorter carrier (looped) is refused: too little texture to loop
    floor_scale: float = 1.0  # multiplies the real rest noise (1 = as recorded)
    # moving-RMS window that demodulates the texture: 125 samples (0.5 s, 5 E windows); see the module
    # docstring ("EMG texture") for the variability it leaves, against the real recording's
    envelope_window: int = 125


@dataclass
class ArmConfig:
    mass_kg: float = 1.0  # paper
    inertia_kgm2: float = 1.0  # paper (about the joint)
    length_m: float = 1.0  # paper
    damping_nms: float = 0.5  # paper
    physics_dt_s: float = 0.004  # paper: dynamics every 4 ms, = one EMG sample
    control_dt_s: float = 0.1  # paper
    horizon_s: float = 3.0  # paper's prediction horizon
    # paper: horizontal plane, no gravity term. With gravity the 1 kg link needs 4.9 N m to hold,
    # more than the subject can make (1.9 N m): set mass_kg 0.2 or less (module docstring, "Gravity")
    gravity: bool = False
    g_mps2: float = 9.81
    com_frac: float = 0.5  # centre of mass at mid-link (uniform link) when gravity is on
    k_r: float = 0.5  # N m/mV, paper
    k_l: float = 0.5  # N m/mV, paper
    u_max_nm: float = 10.0  # paper
    theta0_rad: float = 0.0  # paper
    target_rad: float = math.pi / 2  # paper
    preroll_s: float = 1.0  # EMG chain runs this long before t = 0 so its filters have settled
    subject: SubjectConfig = field(default_factory=SubjectConfig)
    synth: EmgSynthConfig = field(default_factory=EmgSynthConfig)
    processing: EmgProcessingConfig = field(default_factory=EmgProcessingConfig)


# -------------------------------------------------------------------------------------------- physics


class ArmPhysics:
    """One rigid link about a revolute joint; theta = 0 is the start (horizontal when gravity is on)."""

    def __init__(self, config: ArmConfig | None = None):
        self.config = config or ArmConfig()
        self.theta = self.config.theta0_rad
        self.theta_dot = 0.0
        self.theta_ddot = 0.0

    def reset(self, theta: float | None = None, theta_dot: float = 0.0) -> None:
        self.theta = self.config.theta0_rad if theta is None else float(theta)
        self.theta_dot = float(theta_dot)
        self.theta_ddot = 0.0

    def gravity_torque(self, theta: float) -> float:
        c = self.config
        if not c.gravity:
            return 0.0
        return -c.mass_kg * c.g_mps2 * c.com_frac * c.length_m * math.cos(theta)

    def acceleration(self, theta: float, theta_dot: float, tau: float) -> float:
        c = self.config
        return (tau - c.damping_nms * theta_dot + self.gravity_torque(theta)) / c.inertia_kgm2

    def step(self, tau: float, dt: float) -> tuple[float, float]:
        """Semi-implicit Euler (stable for the damped link at 4 ms); returns (theta, theta_dot)."""
        self.theta_ddot = self.acceleration(self.theta, self.theta_dot, tau)
        self.theta_dot += self.theta_ddot * dt
        self.theta += self.theta_dot * dt
        return self.theta, self.theta_dot


# -------------------------------------------------------------------------------------------- subject


class SimulatedSubject:
    """A person reaching for the target through their EMG, with visual delay and motor noise.

    ``command(theta, theta_dot, t)`` is called once per physics step (dt) and returns the
    activations (a_r, a_l) in [0, 1] (fraction of MVC) for the next EMG sample.
    """

    def __init__(self, arm: ArmConfig | None = None, seed: int = 0):
        self.arm = arm or ArmConfig()
        self.cfg = self.arm.subject
        self.rng = np.random.default_rng(seed)
        self.dt = self.arm.physics_dt_s
        self.e_mvc = self.cfg.e_mvc
        self._delay_n = max(0, int(round(self.cfg.visual_delay_s / self.dt)))
        self._sense_n = max(0, int(round(self.cfg.assist_sense_delay_s / self.dt)))
        self.reset()

    # the intended movement, as a function of (predicted) state: what the subject wants to happen
    def intended_accel(self, theta: float, theta_dot: float) -> float:
        c = self.cfg
        w = c.reach_natural_freq_radps
        raw = w * w * (self.arm.target_rad - theta) - 2.0 * c.reach_damping_ratio * w * theta_dot
        ramp = min(1.0, abs(theta_dot) / c.reach_onset_speed_radps) if c.reach_onset_speed_radps > 0 else 1.0
        cap = c.reach_onset_accel_radps2 + (c.reach_max_accel_radps2 - c.reach_onset_accel_radps2) * ramp
        return cap * math.tanh(raw / cap)

    def model_torque(self, theta: float, theta_dot: float, accel: float) -> float:
        """The subject's internal model: torque that gives `accel` at this state."""
        c = self.cfg
        g = 0.0
        if self.arm.gravity:
            a = self.arm
            g = a.mass_kg * a.g_mps2 * a.com_frac * a.length_m * math.cos(theta)
        return c.inertia_model_kgm2 * accel + c.damping_model_nms * theta_dot + g

    @property
    def strongest_net_torque_nm(self) -> float:
        """The largest net torque K_r E_r - K_l E_l its command can make: the agonist at full
        activation, the antagonist at the co-contraction that so much effort brings."""
        a, c = self.arm, self.cfg
        k_mean = 0.5 * (a.k_r + a.k_l)
        return a.k_r * self.e_mvc / (1.0 + c.cocontraction_gain * a.k_l / k_mean)

    def intended_torque(self, theta: float, theta_dot: float) -> float:
        """Net torque the intended movement needs at this state (used as a hand-made assist in tests)."""
        return self.model_torque(theta, theta_dot, self.intended_accel(theta, theta_dot))

    def reset(self) -> None:
        self.t = 0.0
        # bounded histories (a real-time process runs for hours): seen (theta, theta_dot) per step,
        # and the efference copy aligned with it
        keep = max(self._delay_n, self._sense_n) + 3
        self._hist: deque[tuple[float, float]] = deque(maxlen=keep)
        # the subject's gain from activation to torque, per channel (its muscles' own, as the arm's)
        self._torque_per_act = (self.arm.k_r * self.e_mvc, self.arm.k_l * self.e_mvc)
        a0 = self.cfg.onset_e / self.e_mvc
        # own expected net muscle torque per step (efference copy), after the 25-sample EMG window
        self._act_hist: list[tuple[float, float]] = [(a0, a0)] * PAPER_WINDOW
        self._eff_hist: deque[float] = deque([0.0], maxlen=keep)
        self.cocontraction_e = self.cfg.onset_e
        self.expected_assist_nm = 0.0
        self.net_command_nm = 0.0
        self._noise = np.zeros(2)
        self._acc_felt = 0.0

    def _efference_torque(self) -> float:
        acts = np.asarray(self._act_hist[-PAPER_WINDOW:])
        k_r, k_l = self._torque_per_act
        return float(k_r * acts[:, 0].mean() - k_l * acts[:, 1].mean())

    def command(self, theta: float, theta_dot: float, t: float) -> tuple[float, float]:
        c = self.cfg
        dt = self.dt
        self.t = t
        self._hist.append((float(theta), float(theta_dot)))
        # what it sees now happened visual_delay ago
        i = max(0, len(self._hist) - 1 - self._delay_n)  # _hist and _eff_hist have equal lengths
        th_p, thd_p = self._hist[i]
        delay = (len(self._hist) - 1 - i) * dt
        # the robot's share: felt acceleration against what its own (delayed) command should give
        j = len(self._hist) - 1 - self._sense_n
        if j > 0:
            th_s, thd_s = self._hist[j]
            self._acc_felt = (thd_s - self._hist[j - 1][1]) / dt
            felt_external = self.model_torque(th_s, thd_s, self._acc_felt) - self._eff_hist[j]
            self.expected_assist_nm += dt / c.assist_adapt_tau_s * (felt_external - self.expected_assist_nm)
        if c.predict_delay:  # forward model: carry the seen state over the delay with the felt acceleration
            acc = self._acc_felt
            th_hat = th_p + thd_p * delay + 0.5 * acc * delay * delay
            thd_hat = thd_p + acc * delay
        else:
            th_hat, thd_hat = th_p, thd_p
        # the torque it still lacks to follow its intended movement
        accel = self.intended_accel(th_hat, thd_hat) if t >= c.reaction_time_s else 0.0
        needed = self.model_torque(th_hat, thd_hat, accel)
        lack = needed - self.expected_assist_nm
        self.net_command_nm = lack
        # split in torque, each channel through its own gain: k_r E_r - k_l E_l = lack exactly. The
        # co-contraction c is E in both channels, so it makes (k_r - k_l) c of net torque itself
        k_r, k_l = self.arm.k_r, self.arm.k_l
        k_mean = 0.5 * (k_r + k_l)
        cc = self.cocontraction_e
        n = lack - (k_r - k_l) * cc  # net torque the phasic parts must make
        # co-contraction follows effort (the net E at the mean gain), from the onset pre-tension
        cc_target = c.cocontraction_rest_e + c.cocontraction_gain * abs(n) / k_mean
        if t >= c.reaction_time_s:  # pre-tension is held until the reach starts
            self.cocontraction_e += dt / c.cocontraction_tau_s * (cc_target - self.cocontraction_e)
        cc = self.cocontraction_e
        n = lack - (k_r - k_l) * cc
        eps = c.split_smoothing_e * k_mean
        half = 0.5 * math.sqrt(n * n + eps * eps)
        e_r = cc + (half + 0.5 * n - 0.5 * eps) / k_r
        e_l = cc + (half - 0.5 * n - 0.5 * eps) / k_l
        # signal-dependent motor noise, low-pass (Ornstein-Uhlenbeck)
        alpha = dt / c.motor_noise_tau_s
        self._noise += -alpha * self._noise + math.sqrt(2 * alpha) * self.rng.standard_normal(2)
        a_r = e_r / self.e_mvc * (1.0 + c.motor_noise_frac * self._noise[0])
        a_l = e_l / self.e_mvc * (1.0 + c.motor_noise_frac * self._noise[1])
        a_r = min(max(a_r, 0.0), 1.0)
        a_l = min(max(a_l, 0.0), 1.0)
        self._act_hist.append((a_r, a_l))
        if len(self._act_hist) > 4 * PAPER_WINDOW:
            del self._act_hist[: len(self._act_hist) - PAPER_WINDOW]
        # efference copy indexed like _hist: the torque its muscles made during the step just seen
        self._eff_hist.append(self._efference_torque())
        return a_r, a_l


# ---------------------------------------------------------------------------------------- EMG texture


@dataclass(frozen=True)
class EmgTexture:
    """Unit-envelope EMG carriers (agonist, antagonist) and a rest-noise record, at 250 Hz."""

    carrier: tuple[np.ndarray, np.ndarray]  # each 1-D, RMS 1, real spectral shape and fluctuation
    rest_noise: np.ndarray  # 1-D, in units where the source task peak E (eq. 25) is 1
    rest_frac_of_task_peak: float  # E of rest noise / task-peak E in the source
    source: str


def _demodulate(x: np.ndarray, window: int) -> np.ndarray:
    """Offline, centred moving RMS (the texture is built once, offline)."""
    k = np.ones(window) / window
    return np.sqrt(np.convolve(x * x, k, mode="same"))


UCI_CHANNEL_NAMES = ("rectus femoris (E_r)", "biceps femoris (E_l)")


@functools.lru_cache(maxsize=4)
def load_uci_texture(path: str, config_key: tuple = ()) -> EmgTexture:
    """Carriers from rectus femoris and biceps femoris, rest noise from rectus femoris at rest.

    ``config_key`` = (active_frac, envelope_window, min_carrier_s), as in :class:`EmgSynthConfig`.
    Each carrier is its channel's filtered signal divided by its own moving RMS, kept where that RMS
    is in the channel's upper ``active_frac`` (a rank, not a level: it selects the same share of a
    channel that is never clearly active, as the biceps femoris here). Raises ValueError, naming the
    channel, when a carrier comes out shorter than ``min_carrier_s`` or not finite."""
    d = EmgSynthConfig()
    active_frac, window, min_s = config_key or (d.active_frac, d.envelope_window, d.min_carrier_s)
    if not 0.0 < active_frac <= 1.0:
        raise ValueError(f"active_frac must be in (0, 1], got {active_frac}")
    data = np.loadtxt(path, skiprows=UCI_HEADER_LINES)
    pair = data[:, [UCI_RF, UCI_BF]]
    y = filter_offline(pair, UCI_FS_HZ, EmgProcessingConfig())  # 250 Hz, band-passed, notched
    env25 = envelope_sums(np.abs(y), PAPER_WINDOW)  # eq. 25 on the real pair
    peak = env25.max(axis=0)
    rest_level = np.percentile(env25[:, 0], 5)  # rectus femoris relaxes; biceps femoris never does here
    carriers = []
    for ch in range(2):
        rms = _demodulate(y[:, ch], window)
        active = rms >= np.quantile(rms, 1.0 - active_frac)
        # carrier = signal / its own envelope, kept where the muscle is most active
        with np.errstate(divide="ignore", invalid="ignore"):
            carrier = y[active, ch] / rms[active]
            carrier = carrier / np.sqrt(np.mean(carrier**2))
        seconds = len(carrier) / PAPER_FS_HZ
        if seconds < min_s:
            raise ValueError(
                f"UCI EMG texture: the {UCI_CHANNEL_NAMES[ch]} carrier is {len(carrier)} samples "
                f"({seconds:.2f} s), under min_carrier_s = {min_s} s (active_frac {active_frac}, "
                f"envelope_window {window})"
            )
        if not np.all(np.isfinite(carrier)):
            raise ValueError(f"UCI EMG texture: the {UCI_CHANNEL_NAMES[ch]} carrier is not finite")
        carriers.append(carrier)
    rms0 = _demodulate(y[:, 0], PAPER_WINDOW)  # the rest selection keeps its own, short window
    quiet = rms0 < 1.5 * np.percentile(rms0, 5)
    rest = y[quiet, 0] / peak[0]
    log.info(
        "UCI texture: %d/%d carrier samples, %d rest samples, rest at %.1f %% of task peak",
        len(carriers[0]),
        len(carriers[1]),
        len(rest),
        100 * rest_level / peak[0],
    )
    return EmgTexture((carriers[0], carriers[1]), rest, float(rest_level / peak[0]), f"uci:{path}")


def gaussian_texture(seed: int = 0, seconds: float = 60.0) -> EmgTexture:
    """Fallback without the data: white noise band-limited like surface EMG, rest at the UCI level."""
    rng = np.random.default_rng(seed)
    n = int(seconds * PAPER_FS_HZ)
    y = filter_offline(rng.standard_normal((n, 3)), PAPER_FS_HZ)
    y /= y.std(axis=0)
    return EmgTexture((y[:, 0], y[:, 1]), y[:, 2] * 0.038 / (PAPER_WINDOW * 0.8), 0.038, "gaussian")


class EmgSynthesizer:
    """Activations (fraction of MVC) -> raw EMG (mV) at 250 Hz, two channels, real texture.

    ``raw = g_ch * a * carrier_ch + g_rest * rest_noise``: amplitude-modulated real carrier plus the
    real electrode noise floor. The gains are calibrated through the processing chain so that a
    constant activation a gives E (eq. 25) = a * e_mvc on average, and rest reads at the recording's
    relative rest level times ``uci_task_peak_mvc_frac``.
    """

    fs_hz = PAPER_FS_HZ

    def __init__(self, e_mvc: float, config: EmgSynthConfig | None = None, seed: int = 0):
        self.config = cfg = config or EmgSynthConfig()
        self.e_mvc = float(e_mvc)
        self.rng = np.random.default_rng(seed)
        self.texture = self._load(cfg, seed)
        tex = self.texture
        # calibrate gains through the same chain the measurement uses
        self._gain = np.zeros(2)
        for ch in range(2):
            e_unit = self._mean_envelope(tex.carrier[ch])
            self._gain[ch] = self.e_mvc / e_unit if e_unit > 0 else math.nan
        rest_frac_mvc = tex.rest_frac_of_task_peak * cfg.uci_task_peak_mvc_frac
        e_rest_unit = self._mean_envelope(tex.rest_noise)
        self._rest_gain = (
            cfg.floor_scale * rest_frac_mvc * self.e_mvc / e_rest_unit if e_rest_unit > 0 else math.nan
        )
        self.rest_mvc_frac = cfg.floor_scale * rest_frac_mvc
        # a gain that is not finite would put NaN into every state from here on, silently
        for name, g in (
            ("E_r carrier", self._gain[0]),
            ("E_l carrier", self._gain[1]),
            ("rest noise", self._rest_gain),
        ):
            if not math.isfinite(g) or g < 0:
                raise ValueError(f"EMG synthesiser ({tex.source}): the {name} gain is {g}, not a finite gain")
        n_c = [len(c) for c in tex.carrier]
        self._pos = [int(self.rng.integers(0, n)) for n in n_c]
        self._rest_pos = [int(self.rng.integers(0, len(tex.rest_noise))) for _ in range(2)]

    @staticmethod
    def _load(cfg: EmgSynthConfig, seed: int) -> EmgTexture:
        if cfg.texture == "gaussian":
            return gaussian_texture(seed)
        from hilo.data.paths import DataNotFound, data_path

        try:
            path = data_path(*UCI_FILE)
        except DataNotFound:
            if cfg.texture == "uci":
                raise
            log.warning("UCI EMG data not found: synthesising EMG from band-limited Gaussian noise")
            return gaussian_texture(seed)
        return load_uci_texture(str(Path(path)), (cfg.active_frac, cfg.envelope_window, cfg.min_carrier_s))

    @staticmethod
    def _mean_envelope(x: np.ndarray) -> float:
        """Mean E (eq. 25) of x played in a loop, as the synthesiser plays it: the chain settles on the
        loop's last second, then E is measured over one whole pass of x."""
        x = np.asarray(x, dtype=float)
        settle = int(PAPER_FS_HZ)
        lead = np.resize(x[::-1], settle)[::-1]  # the last second of the loop, wrapped if x is shorter
        proc = EmgProcessor(PAPER_FS_HZ, n_channels=1)
        r = proc.rectify(np.concatenate([lead, x])[:, None])[settle:]
        e = envelope_sums(r, PAPER_WINDOW)
        return float(e.mean()) if len(e) else math.nan

    def _take(self, arr: np.ndarray, pos: int, n: int) -> tuple[np.ndarray, int]:
        idx = (pos + np.arange(n)) % len(arr)
        return arr[idx], (pos + n) % len(arr)

    def block(self, a_r: float, a_l: float, n: int) -> np.ndarray:
        """n raw samples (mV), shape (n, 2), at constant activations a_r, a_l."""
        out = np.empty((n, 2))
        for ch, a in enumerate((a_r, a_l)):
            c, self._pos[ch] = self._take(self.texture.carrier[ch], self._pos[ch], n)
            r, self._rest_pos[ch] = self._take(self.texture.rest_noise, self._rest_pos[ch], n)
            out[:, ch] = self._gain[ch] * float(a) * c + self._rest_gain * r
        return out


# ---------------------------------------------------------------------------------------- environment


class AssistedArmEnv:
    """Control-rate environment: state [theta, theta_dot, E_r, E_l] every 0.1 s; action u (N m)."""

    def __init__(self, config: ArmConfig | None = None, seed: int = 0):
        self.config = cfg = config or ArmConfig()
        self.seed = seed
        self.control_dt = cfg.control_dt_s
        self.physics_dt = cfg.physics_dt_s
        self.substeps = int(round(cfg.control_dt_s / cfg.physics_dt_s))
        if abs(self.substeps * cfg.physics_dt_s - cfg.control_dt_s) > 1e-9:
            raise ValueError("control_dt must be a whole number of physics steps")
        self.horizon_steps = int(round(cfg.horizon_s / cfg.control_dt_s))
        self.target = cfg.target_rad
        self.u_max = cfg.u_max_nm
        self.state_dim = 4
        self.e_mvc = cfg.subject.e_mvc
        self._episode = 0
        self.physics = ArmPhysics(cfg)
        self.subject = SimulatedSubject(cfg, seed=seed)
        if cfg.gravity:
            hold = cfg.mass_kg * cfg.g_mps2 * cfg.com_frac * cfg.length_m  # at its worst, horizontal
            strongest = self.subject.strongest_net_torque_nm
            if hold > strongest:
                log.warning(
                    "gravity: holding the %.2f kg link horizontal takes %.2f N m, more than the simulated "
                    "subject's strongest net torque (%.2f N m): unassisted the arm falls; a mass_kg of "
                    "%.2f or less leaves it half its strength for the reach",
                    cfg.mass_kg, hold, strongest, 0.5 * strongest / (cfg.g_mps2 * cfg.com_frac * cfg.length_m),
                )  # fmt: skip
        self.synth = EmgSynthesizer(self.e_mvc, cfg.synth, seed=seed + 7919)
        self.processor = EmgProcessor(PAPER_FS_HZ, 2, cfg.processing)
        self._ring = np.zeros((PAPER_WINDOW, 2))
        self._ring_i = 0
        self.t = 0.0
        self._last_e = np.zeros(2)
        self.trace: dict[str, list] = {}
        self.reset()

    @property
    def emg_texture_source(self) -> str:
        return self.synth.texture.source

    def _emg_sample(self, a_r: float, a_l: float) -> np.ndarray:
        raw = self.synth.block(a_r, a_l, 1)
        rect = self.processor.rectify(raw)[0]
        self._ring[self._ring_i] = rect
        self._ring_i = (self._ring_i + 1) % PAPER_WINDOW
        return raw[0]

    def _state(self) -> np.ndarray:
        return np.array([self.physics.theta, self.physics.theta_dot, self._last_e[0], self._last_e[1]])

    def reset(self) -> np.ndarray:
        """Arm at rest at theta0; the subject pre-tensed at E0 (paper's mu_0), EMG chain settled."""
        cfg = self.config
        self.new_episode()
        self.processor.reset()
        n_pre = int(round(cfg.preroll_s / self.physics_dt))
        n_pre += (-n_pre) % PAPER_WINDOW
        for _ in range(n_pre):  # arm held still; the EMG chain and window fill at the onset level
            self.pretension_sample()
        return self.begin_reach()

    def new_episode(self) -> None:
        """Arm back at theta0 at rest, the subject reset, a new noise stream; the EMG chain as it is
        (a live world goes on with it, then sends the pre-tension out: ``pretension_sample``)."""
        # a new seed stream per episode, reproducible from the env seed
        ss = np.random.SeedSequence([self.seed, self._episode])
        s1, s2 = ss.spawn(2)
        self._episode += 1
        self.subject.rng = np.random.default_rng(s1)
        self.synth.rng = np.random.default_rng(s2)
        self.synth._pos = [int(self.synth.rng.integers(0, len(c))) for c in self.synth.texture.carrier]
        self.physics.reset()
        self.subject.reset()

    def pretension_sample(self) -> np.ndarray:
        """One EMG sample of the pre-tension before a reach: the arm held at theta0, both channels at
        the onset co-contraction (E0, the paper's mu_0); returns the raw sample (mV, shape (2,))."""
        a0 = self.config.subject.onset_e / self.e_mvc
        self.physics.reset()
        return self._emg_sample(a0, a0)

    def begin_reach(self) -> np.ndarray:
        """t = 0 of the reach: E is the last 25 samples' sum (the pre-tension's); returns the state."""
        self._last_e = self._ring.sum(axis=0)
        self.t = 0.0
        self.trace = {"t": [], "theta": [], "theta_dot": [], "raw": [], "a": [], "u": []}
        return self._state()

    def step(self, u: float) -> np.ndarray:
        u = float(np.clip(u, -self.u_max, self.u_max))
        if not math.isfinite(u):
            u = 0.0
        for _ in range(self.substeps):
            self.substep(u)
        # the ring now holds exactly this control period's 25 rectified samples (eq. 25)
        self._last_e = self._ring.sum(axis=0)
        return self._state()

    def substep(self, u: float) -> np.ndarray:
        """One physics step (4 ms, one EMG sample) with robot torque u (N m, applied as given: the
        caller limits it); returns the raw EMG sample (mV, shape (2,)). A real-time simulator calls
        this at 250 Hz with the torque its actuator reports; ``step`` calls it 25 times."""
        cfg = self.config
        ph = self.physics
        a_r, a_l = self.subject.command(ph.theta, ph.theta_dot, self.t)
        raw = self._emg_sample(a_r, a_l)
        e_slide = self._ring.sum(axis=0)  # eq. 25 as a running sum: the muscle torque path
        tau = u + cfg.k_r * e_slide[0] - cfg.k_l * e_slide[1]
        ph.step(tau, self.physics_dt)
        self.t += self.physics_dt
        tr = self.trace
        tr["t"].append(self.t)
        tr["theta"].append(ph.theta)
        tr["theta_dot"].append(ph.theta_dot)
        tr["raw"].append(raw)
        tr["a"].append((a_r, a_l))
        tr["u"].append(u)
        return raw

    def percent_mvc(self) -> tuple[float, float]:
        """%MVC of E_r, E_l over the last control period (E / E_mvc, the paper's Sec. V-B)."""
        p = 100.0 * self._last_e / self.e_mvc
        return float(p[0]), float(p[1])

    def rollout(self, policy, steps: int | None = None) -> dict[str, np.ndarray]:
        """Run one episode with ``policy(state) -> u``; returns states (T+1, 4), actions, %MVC (T, 2)."""
        steps = self.horizon_steps if steps is None else steps
        x = self.reset()
        xs, us, mvc = [x], [], []
        for _ in range(steps):
            u = float(np.clip(policy(x), -self.u_max, self.u_max))
            x = self.step(u)
            xs.append(x)
            us.append(u)
            mvc.append(self.percent_mvc())
        return {"states": np.array(xs), "actions": np.array(us), "percent_mvc": np.array(mvc)}
