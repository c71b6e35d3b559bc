"""The EMG service's pipeline without the bus: raw blocks from any source -> the two channels
(E_r, E_l) -> causal processing at 250 Hz -> E at 10 Hz (eq. 25) -> %MVC, with the health of the
source judged on the raw samples.

A block with non-finite samples never reaches the filters (their state would stay NaN for good):
it is replaced by zeros of the same length, so the E windows keep their timing, and the health
reads NAN until the window is clean again. Health is judged per block on the raw samples
(hilo.emg.sources.EmgHealthMonitor): flat line, saturation, NaN, and no data for longer than
the disconnect timeout."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hilo.algorithms.emg_processing import EmgProcessingConfig, EmgProcessor, MvcCalibration
from hilo.emg.sources import EmgHealth, EmgHealthMonitor, HealthConfig

log = logging.getLogger(__name__)


@dataclass
class MvcConfig:
    # E_max per channel (E_r, E_l) when no calibration is run or loaded: the simulated subject's
    # E_mvc (onset E0 = 1.5 at 30 % MVC, hilo.algorithms.assisted_arm), in the paper's units
    e_max: tuple[float, float] = (5.0, 5.0)
    #: > 0: the first calibration_s of data is the MVC trial (the subject contracts maximally);
    #: E_max is taken from it and saved to `file`.
    calibration_s: float = 0.0
    percentile: float = 99.5  # rejects a single spike (100 is the paper's plain maximum)
    #: JSON with {"e_max": [r, l]}: loaded at start when calibration_s is 0 and it exists.
    file: str = ""
    #: An envelope beyond this many times a measured E_max (a calibration trial's or its file's; not
    #: the configured default, which another subject's EMG may well exceed) is no contraction: an
    #: artefact the raw bound let through (HealthConfig.artefact_mv). Health ARTEFACT for its hold.
    artefact_e_factor: float = 3.0

    def validate(self) -> None:
        e = np.asarray(self.e_max, dtype=float)
        if e.shape != (2,) or not (np.all(np.isfinite(e)) and np.all(e > 0)):
            raise ValueError(f"mvc.e_max = {self.e_max!r} must be two positive finite values (E_r, E_l)")
        if not (np.isfinite(self.artefact_e_factor) and self.artefact_e_factor > 1):
            raise ValueError(f"mvc.artefact_e_factor = {self.artefact_e_factor!r} must be above 1")


@dataclass
class PipelineConfig:
    #: Source columns for (E_r, E_l); -1: the channel is absent and reads 0 (one-channel files).
    channels: tuple[int, int] = (0, 1)
    #: Where the signal clips, in mV (0: unknown): the front end's limit when it is below the source's
    #: own (an ADC's full scale); the lower of the two is judged.
    rail_mv: float = 0.0
    processing: EmgProcessingConfig = field(default_factory=EmgProcessingConfig)
    health: HealthConfig = field(default_factory=HealthConfig)
    mvc: MvcConfig = field(default_factory=MvcConfig)


@dataclass(frozen=True)
class Envelope:
    e: tuple[float, float]  # E_r, E_l (eq. 25)
    mvc_pct: tuple[float, float]
    health: EmgHealth
    stamp_ns: int  # wall-clock time of the window's last sample


class EmgPipeline:
    """feed(block, fs, now, stamp_ns) -> the envelopes that block completed."""

    def __init__(self, cfg: PipelineConfig | None = None):
        self.cfg = cfg or PipelineConfig()
        self.cfg.mvc.validate()
        self.processor: EmgProcessor | None = None
        self.monitor: EmgHealthMonitor | None = None
        self.fs_in: float | None = None
        self.n_source_channels: int | None = None
        self.health = EmgHealth.NO_DATA_YET
        self._t_start: float | None = None  # the first time the pipeline was asked or fed
        self.nan_blocks = 0
        self.artefact_blocks = 0
        self.blocks = 0
        self.calibration = MvcCalibration(np.asarray(self.cfg.mvc.e_max, dtype=float))
        self._calib_e: list[np.ndarray] = []
        self._calib_done = self.cfg.mvc.calibration_s <= 0
        self.calibrated = False  # E_max measured on this subject (a trial, or its file), not configured
        self._calib_t0: float | None = None
        self._load_calibration()

    def _load_calibration(self) -> None:
        f = self.cfg.mvc.file
        if self.cfg.mvc.calibration_s <= 0 and f and Path(f).exists():
            # a bad file (cut short, edited by hand) must not keep `hilo emg` from starting
            try:
                e_max = np.asarray(json.loads(Path(f).read_text())["e_max"], dtype=float)
                if e_max.shape != (2,) or not (np.all(np.isfinite(e_max)) and np.all(e_max > 0)):
                    raise ValueError(f"e_max {e_max.tolist()} is not two positive finite values")
            except (OSError, ValueError, KeyError, TypeError) as err:
                log.warning(
                    "MVC calibration %s unusable (%s): keeping E_max %s", f, err, self.calibration.e_max
                )
                return
            self.calibration = MvcCalibration(e_max)
            self.calibrated = True
            log.info("MVC calibration loaded from %s: E_max %s", f, e_max)

    def _setup(self, fs: float, n_source: int, rail_mv: float | None) -> None:
        c = self.cfg
        for ch in c.channels:
            if ch >= n_source:
                raise ValueError(f"channel {ch} requested, the source has {n_source}")
        # a rate or layout the processing refuses leaves no half set-up state behind: the next block
        # of that source is refused again (and the source reads DISCONNECTED), never processed as if
        # it came at the old rate
        self.processor, self.monitor, self.fs_in, self.n_source_channels = None, None, None, None
        processor = EmgProcessor(fs, 2, c.processing)
        # the lower of the source's (its ADC's) and the configured one (an amplifier clipping first)
        rail = min((r for r in (rail_mv, c.rail_mv) if r), default=None)
        present = [i for i, ch in enumerate(c.channels) if ch >= 0]  # an absent channel is not judged
        self.monitor = EmgHealthMonitor(fs, len(present), rail, c.health, c.processing.mains_hz)
        self.processor, self._present = processor, present
        self.fs_in, self.n_source_channels = fs, n_source
        log.info("EMG pipeline: %d source channel(s) at %.0f Hz, rail %s mV", n_source, fs, rail)

    def select(self, block: np.ndarray) -> np.ndarray:
        x = np.asarray(block, dtype=float)
        out = np.zeros((len(x), 2))
        for i, ch in enumerate(self.cfg.channels):
            if ch >= 0:
                out[:, i] = x[:, ch]
        return out

    def feed(
        self, block: np.ndarray, fs_hz: float, now: float, stamp_ns: int, rail_mv: float | None = None
    ) -> list[Envelope]:
        if self._t_start is None:
            self._t_start = now
        x = np.asarray(block, dtype=float)
        if x.ndim == 1:
            x = x[:, None]
        if self.processor is None or fs_hz != self.fs_in or x.shape[1] != self.n_source_channels:
            self._setup(fs_hz, x.shape[1], rail_mv)
        assert self.processor is not None and self.monitor is not None
        y = self.select(x)
        self.blocks += 1
        if self.monitor.after_gap(now):  # back after a disconnect: no envelope window spans the gap
            self.processor.reset()
        self.health = self.monitor.update(y[:, self._present], now)
        if not np.all(np.isfinite(y)):
            self.nan_blocks += 1
            y = np.zeros_like(y)  # keep the windows' timing, never the NaN in the filter state
        elif self.monitor.artefact_in_block:  # an absent channel reads 0: the monitor saw every sample
            self.artefact_blocks += 1
            y = np.zeros_like(y)  # nor an artefact's energy, which the filters would ring with
        out = self.processor.process(y)
        if len(out.envelope) == 0:
            return []
        fs_out = self.processor.config.fs_out_hz
        total = self.processor._n_out
        res = []
        bound = self.cfg.mvc.artefact_e_factor * self.calibration.e_max
        for e, end in zip(out.envelope, out.envelope_end_index, strict=True):
            # not during the MVC trial: E_max is what it measures
            beyond = [i for i, ch in enumerate(self._present) if self.calibrated and e[ch] > bound[ch]]
            for i in beyond:
                self.monitor.flag_artefact(i, now)
            if beyond:
                self.health = self.monitor.check(now)
            # an envelope of the MVC trial says so where the source is healthy: the subject contracts
            # maximally, and assistance (or exploration) on top of it would skew E_max and push them
            health = (
                EmgHealth.CALIBRATING if self.calibrating and self.health is EmgHealth.OK else self.health
            )
            self._calibrate(e, now)
            pct = self.calibration.percent(e)
            stamp = stamp_ns - int((total - int(end)) / fs_out * 1e9)
            res.append(Envelope((float(e[0]), float(e[1])), (float(pct[0]), float(pct[1])), health, stamp))
        return res

    @property
    def calibrating(self) -> bool:
        """Whether the MVC trial (`calibration_s` > 0) is still to finish."""
        return not self._calib_done

    def check(self, now: float) -> EmgHealth:
        """Health without new data: a source silent for the disconnect timeout, or one that has given
        nothing for `startup_timeout_s` since the start (never opened, or its blocks unusable), is
        DISCONNECTED."""
        if self._t_start is None:
            self._t_start = now
        if self.monitor is not None:
            self.health = self.monitor.check(now)
        elif now - self._t_start > self.cfg.health.startup_timeout_s:
            self.health = EmgHealth.DISCONNECTED
        return self.health

    def _calibrate(self, e: np.ndarray, now: float) -> None:
        if self._calib_done:
            return
        if self._calib_t0 is None:
            self._calib_t0 = now
        if self.health is EmgHealth.OK:
            self._calib_e.append(e)
        if now - self._calib_t0 < self.cfg.mvc.calibration_s:
            return
        self._calib_done = True
        present = self._present  # an absent channel keeps its configured E_max
        try:
            e = np.asarray(self._calib_e).reshape(-1, 2)[:, present]
            cal = MvcCalibration.from_envelopes(e, self.cfg.mvc.percentile)
        except ValueError as err:
            log.warning("MVC calibration failed (%s): keeping E_max %s", err, self.calibration.e_max)
            return
        e_max = self.calibration.e_max.copy()
        e_max[present] = cal.e_max
        self.calibration = cal = MvcCalibration(e_max)
        self.calibrated = True
        log.info("MVC calibration from %d windows: E_max %s", len(self._calib_e), cal.e_max)
        if self.cfg.mvc.file:
            p = Path(self.cfg.mvc.file)
            try:  # written whole or not at all; a full disk costs the file, not the source
                p.parent.mkdir(parents=True, exist_ok=True)
                tmp = p.with_name(p.name + ".tmp")
                tmp.write_text(json.dumps({"e_max": cal.e_max.tolist()}) + "\n")
                tmp.replace(p)
            except OSError as err:
                log.warning("MVC calibration not saved to %s: %s", p, err)
