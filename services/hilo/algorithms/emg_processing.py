"""Causal EMG processing: raw blocks (any rate from 250 Hz up) -> rectified 250 Hz -> E at 10 Hz.

The chain follows the assistive-PILCO paper (papers/assistive-pilco-emg.md, Sec. V-A): EMG sampled
every 4 ms, full-wave rectified, and summed over 25 samples into E (eq. 25), one value per 0.1 s
control period. Before rectification we band-pass and notch the mains, as any surface-EMG front end
does. Everything is causal and carries its filter state from block to block (``sosfilt`` with
``zi``), so processing a stream in blocks of any size gives exactly what processing it whole gives;
zero-phase filtering (``sosfiltfilt``) would look ahead and is kept to offline analysis
(:func:`filter_offline`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
from scipy import signal

log = logging.getLogger(__name__)

PAPER_FS_HZ = 250.0  # the paper's EMG sampling time, 0.004 s
PAPER_WINDOW = 25  # eq. 25: E sums 25 rectified samples, one E per 0.1 s


@dataclass
class EmgProcessingConfig:
    fs_out_hz: float = PAPER_FS_HZ  # the paper's EMG rate (dt = 0.004 s)
    # 20 Hz high-pass removes motion artefact and electrode drift (the usual surface-EMG corner);
    # 110 Hz stays below the 125 Hz Nyquist of 250 Hz with room for the filter's roll-off.
    band_hz: tuple[float, float] = (20.0, 110.0)
    band_order: int = 4  # Butterworth order per edge: -80 dB/decade, short transient
    mains_hz: float | None = 50.0  # European mains (the UCI set is from Spain); 60 in the Americas
    notch_q: float = 30.0  # about 1.7 Hz wide at 50 Hz: mains drifts less than that
    window: int = PAPER_WINDOW  # samples summed into one E (eq. 25)
    aa_order: int = 8  # anti-alias low-pass before decimation
    aa_cutoff_frac: float = 0.8  # of the output Nyquist: 100 Hz at 250 Hz, above the 110 Hz band edge's knee


@dataclass
class ProcessedBlock:
    rectified: np.ndarray  # (m, channels) full-wave rectified, filtered samples at fs_out
    envelope: np.ndarray  # (k, channels) E values (eq. 25) completed in this block
    envelope_end_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    # index (at fs_out, counted from the first output sample) one past the last sample of each E


def _as_2d(block: np.ndarray, n_channels: int) -> np.ndarray:
    x = np.asarray(block, dtype=float)
    if x.ndim == 1:
        x = x[:, None] if n_channels == 1 else x[None, :]
    if x.ndim != 2 or x.shape[1] != n_channels:
        raise ValueError(f"expected a (samples, {n_channels}) block, got shape {np.shape(block)}")
    return x


class CausalResampler:
    """Causal resampling to fs_out with an anti-alias low-pass whose state spans blocks.

    An integer ratio decimates (every factor-th filtered sample). Any other ratio above 1 (a 1024 Hz
    amplifier, a 2000 Hz file) interpolates the filtered signal linearly at the output instants
    k / fs_out: causal, since output k needs only the input samples up to just after it, and exact on
    the sample grid, so block sizes do not change the result. Linear interpolation between samples at
    fs_in >= 2 fs_out passes the 110 Hz band edge with a loss of a few per cent at most (sinc^2 of
    110 / fs_in). Below fs_out the band-pass would lie above the source's Nyquist: refused."""

    def __init__(self, fs_in_hz: float, fs_out_hz: float, n_channels: int, cfg: EmgProcessingConfig):
        ratio = fs_in_hz / fs_out_hz
        if not ratio >= 1.0 - 1e-9:
            raise ValueError(f"source rate {fs_in_hz} Hz is below the processing rate {fs_out_hz} Hz")
        factor = int(round(ratio))
        self.n_channels = n_channels
        self._phase = 0  # input samples consumed modulo factor (integer ratio)
        if abs(ratio - factor) <= 1e-9:
            self.factor: int | None = factor
        else:
            self.factor = None
            # output k lies at input index k * num / den, in exact integers: no drift over hours
            r = Fraction(fs_in_hz).limit_denominator(10**6) / Fraction(fs_out_hz).limit_denominator(10**6)
            self._num, self._den = r.numerator, r.denominator
            self._k = 0  # next output sample
            self._n_in = 0  # input samples consumed
            self._last: np.ndarray | None = None  # the last filtered input sample (index _n_in - 1)
        if ratio > 1.0 + 1e-9:
            self._sos = signal.butter(
                cfg.aa_order, cfg.aa_cutoff_frac * fs_out_hz / 2, btype="low", fs=fs_in_hz, output="sos"
            )
            self._zi = np.zeros((self._sos.shape[0], 2, n_channels))
        else:
            self._sos = None

    def reset(self) -> None:
        self._phase = 0
        if self.factor is None:
            self._k, self._n_in, self._last = 0, 0, None
        if self._sos is not None:
            self._zi[:] = 0.0

    def process(self, x: np.ndarray) -> np.ndarray:
        if self._sos is None or len(x) == 0:
            return x
        y, self._zi = signal.sosfilt(self._sos, x, axis=0, zi=self._zi)
        if self.factor is not None:
            # keep input samples whose global index is a multiple of factor
            start = (-self._phase) % self.factor
            self._phase = (self._phase + len(x)) % self.factor
            return y[start :: self.factor]
        return self._interpolate(y)

    def _interpolate(self, y: np.ndarray) -> np.ndarray:
        base = self._n_in if self._last is None else self._n_in - 1  # global index of z[0]
        z = y if self._last is None else np.vstack([self._last[None], y])
        end = self._n_in + len(y) - 1  # global index of the newest sample
        # every output at or before the newest sample: one strictly before it has its right neighbour
        # here, one exactly on it needs none
        k_max = (end * self._den) // self._num
        ks = np.arange(self._k, k_max + 1, dtype=np.int64)
        pos_num = ks * self._num
        i0 = pos_num // self._den
        frac = (pos_num % self._den) / self._den
        j0 = i0 - base
        j1 = np.minimum(j0 + 1, len(z) - 1)
        out = z[j0] * (1.0 - frac)[:, None] + z[j1] * frac[:, None]
        if len(ks):
            self._k = int(ks[-1]) + 1
        self._n_in += len(y)
        self._last = y[-1].copy()
        return out


class EmgProcessor:
    """Raw EMG blocks -> rectified samples at 250 Hz and E (eq. 25) at 10 Hz, causally.

    ``process(block)`` accepts any number of samples (also zero or one) and returns what became
    available; E windows are consecutive, non-overlapping, and counted from the first output sample.
    """

    def __init__(self, fs_in_hz: float, n_channels: int = 2, config: EmgProcessingConfig | None = None):
        self.config = cfg = config or EmgProcessingConfig()
        self.fs_in_hz = float(fs_in_hz)
        self.n_channels = n_channels
        self.resampler = CausalResampler(fs_in_hz, cfg.fs_out_hz, n_channels, cfg)
        fs = cfg.fs_out_hz
        sections = [signal.butter(cfg.band_order, cfg.band_hz, btype="bandpass", fs=fs, output="sos")]
        if cfg.mains_hz is not None and cfg.mains_hz < fs / 2:
            b, a = signal.iirnotch(cfg.mains_hz, cfg.notch_q, fs=fs)
            sections.append(signal.tf2sos(b, a))
        self._sos = np.vstack(sections)
        self._zi = np.zeros((self._sos.shape[0], 2, n_channels))
        self._acc = np.zeros(n_channels)  # partial sum of the current E window
        self._acc_n = 0
        self._n_out = 0  # output samples so far

    @property
    def sos(self) -> np.ndarray:
        return self._sos

    def reset(self) -> None:
        self.resampler.reset()
        self._zi[:] = 0.0
        self._acc[:] = 0.0
        self._acc_n = 0
        self._n_out = 0

    def rectify(self, block: np.ndarray) -> np.ndarray:
        """Resample, band-pass, notch, full-wave rectify; advances the filter state."""
        x = _as_2d(block, self.n_channels)
        x = self.resampler.process(x)
        if len(x) == 0:
            return np.zeros((0, self.n_channels))
        y, self._zi = signal.sosfilt(self._sos, x, axis=0, zi=self._zi)
        return np.abs(y)

    def process(self, block: np.ndarray) -> ProcessedBlock:
        r = self.rectify(block)
        w = self.config.window
        envs: list[np.ndarray] = []
        ends: list[int] = []
        i = 0
        m = len(r)
        while i < m:
            take = min(w - self._acc_n, m - i)
            self._acc += r[i : i + take].sum(axis=0)
            self._acc_n += take
            i += take
            if self._acc_n == w:
                envs.append(self._acc.copy())
                ends.append(self._n_out + i)
                self._acc[:] = 0.0
                self._acc_n = 0
        self._n_out += m
        env = np.array(envs).reshape(-1, self.n_channels)
        return ProcessedBlock(r, env, np.array(ends, dtype=np.int64))


def filter_offline(x: np.ndarray, fs_in_hz: float, config: EmgProcessingConfig | None = None) -> np.ndarray:
    """Zero-phase version of the chain up to rectification (offline analysis only: it looks ahead).

    Returns the band-passed, notched signal at fs_out (not rectified), shape (samples, channels).
    """
    cfg = config or EmgProcessingConfig()
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    # a small fraction: resample_poly's filter grows with up and down (1024 Hz: 125/512; a rate just off
    # a round one, 1000.000001 Hz, is taken as 1000 Hz rather than as 250000000/1000000001)
    r = (Fraction(cfg.fs_out_hz) / Fraction(fs_in_hz)).limit_denominator(1000)
    if r != 1:
        x = signal.resample_poly(x, r.numerator, r.denominator, axis=0)
    sos = signal.butter(cfg.band_order, cfg.band_hz, btype="bandpass", fs=cfg.fs_out_hz, output="sos")
    y = signal.sosfiltfilt(sos, x, axis=0)
    if cfg.mains_hz is not None and cfg.mains_hz < cfg.fs_out_hz / 2:
        b, a = signal.iirnotch(cfg.mains_hz, cfg.notch_q, fs=cfg.fs_out_hz)
        y = signal.filtfilt(b, a, y, axis=0)
    return y


def envelope_sums(rectified: np.ndarray, window: int = PAPER_WINDOW) -> np.ndarray:
    """Eq. 25 over a whole rectified recording: consecutive sums of `window` samples (tail dropped)."""
    r = np.asarray(rectified, dtype=float)
    if r.ndim == 1:
        r = r[:, None]
    k = len(r) // window
    return r[: k * window].reshape(k, window, r.shape[1]).sum(axis=1)


@dataclass
class MvcCalibration:
    """%MVC = E / E_max (the paper, Sec. V-B), with E_max per channel from a calibration recording.

    ``rest`` (optional) is the relaxed level, subtracted before normalising when the front end's noise
    floor should read as 0 %MVC; the paper does not subtract it, so it defaults to zero.
    """

    e_max: np.ndarray
    rest: np.ndarray | None = None

    @classmethod
    def from_envelopes(
        cls, envelopes: np.ndarray, percentile: float = 100.0, rest_percentile: float | None = None
    ) -> MvcCalibration:
        """E_max from envelopes (k, channels) recorded during maximal contractions.

        percentile=100 is the paper's maximum; a slightly lower one (99.5) rejects a single spike.
        rest_percentile, when given, also takes the rest level from the same recording.
        """
        e = np.asarray(envelopes, dtype=float)
        if e.ndim == 1:
            e = e[:, None]
        e = e[np.all(np.isfinite(e), axis=1)]
        if len(e) == 0:
            raise ValueError("no finite envelope values to calibrate on")
        e_max = np.percentile(e, percentile, axis=0)
        rest = None if rest_percentile is None else np.percentile(e, rest_percentile, axis=0)
        if np.any(e_max <= (0 if rest is None else rest)):
            raise ValueError(f"calibration maximum {e_max} is not above rest; is the channel connected?")
        return cls(e_max=e_max, rest=rest)

    def percent(self, e: np.ndarray) -> np.ndarray:
        e = np.asarray(e, dtype=float)
        if self.rest is None:
            return 100.0 * e / self.e_max
        return 100.0 * np.maximum(e - self.rest, 0.0) / (self.e_max - self.rest)
