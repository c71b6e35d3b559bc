"""The walker's perception chain in one process, for closed-loop evaluation: the leg tracker on the
simulated scans (carried by odometry) and the intention models' forecasts, exactly as `hilo
sensing` and `hilo intention` compute them, without the bus. The planner sees only this."""

from __future__ import annotations

import math

import numpy as np

from hilo.algorithms.legtracking.odom_frame import OdomFrameTracker
from hilo.algorithms.legtracking.scan import ScanGeometry
from hilo.algorithms.legtracking.tracker import TrackerConfig
from hilo.intention.predictor import DesiredCoupling, IntentionPredictor


class LivePerception:
    """update(scan ranges, stamp, odometry pose) -> (states (T, 4), coupling (T, 2), orientation, lost),
    all in the odometry frame."""

    def __init__(
        self, laser_geometry: dict, mount: tuple[float, float, float], predictor: IntentionPredictor
    ):
        g = laser_geometry
        geom = ScanGeometry(
            g["angle_min"], g["angle_increment"], g["n_beams"], g["range_min"], g["range_max"]
        )
        self.tracker = OdomFrameTracker(geom, TrackerConfig.rollator(), mount)
        self.predictor = predictor
        self.desired = DesiredCoupling()
        self._last = None
        self.gait_phase = math.nan  # the tracker's, rad (NaN: unknown)

    def update(self, ranges: np.ndarray, stamp_s: float, odom_pose: np.ndarray):
        est, odom = self.tracker.update(ranges, stamp_s, odom_pose)
        # as the planner service reads hilo sensing's message: a phase once a stride is known
        known = est.found and math.isfinite(est.stride_estimate_m) and est.stride_estimate_m > 0
        self.gait_phase = est.gait_phase_rad if known else math.nan
        if not est.found or odom is None:
            self.predictor.forget("user")
            self.desired.reset()
            if self._last is None:
                return None
            states, coupling, orientation, _ = self._last
            held = np.repeat(states[:1], len(states), 0)
            held[:, 2:] = 0.0  # a lost user is taken to stand where last seen
            return held, coupling, orientation, True
        (x, y), (vx, vy) = odom.xy, odom.vxy
        heading = math.atan2(vy, vx) if math.hypot(vx, vy) > 0.1 else odom.orientation
        stride = est.stride_estimate_m if math.isfinite(est.stride_estimate_m) else 0.0  # as `hilo sensing`
        fc = self.predictor.update("user", [x, y, vx, vy], self.desired.features(stride, heading))
        self.desired.advance(fc.coupling)
        self._last = (fc.states, fc.coupling, odom.orientation, False)
        return self._last
