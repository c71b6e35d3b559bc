"""The walker world's ticks as hilo messages: the laser's scan and the ground truth. Shared by the live
simulator and the offline recording builder, so both publish exactly the same thing."""

from __future__ import annotations

from hilo.core import messages as m


def scan_message(geometry: dict, ranges) -> m.LaserScan:
    g = geometry
    scan = m.LaserScan(
        angle_min=g["angle_min"], angle_max=g["angle_max"], angle_increment=g["angle_increment"],
        scan_time=g["scan_time_s"], range_min=g["range_min"], range_max=g["range_max"],
    )  # fmt: skip
    scan.ranges.extend(ranges.tolist())
    return scan


def truth_message(tick, world, trajectory: str, profile: str, standing: bool = False) -> m.SimTruth:
    """SimTruth of one WalkerWorld tick (the user's velocity is zero while they stand at the start)."""
    tr = tick.truth
    truth = m.SimTruth(trajectory=trajectory, profile=profile)
    k = min(tick.k, len(world.user.t) - 1)
    # the step length the reference was made from, computed once for the walk (recomputed per tick it
    # cost 25 ms a tick on a 15 min walk); before the first stride ReferenceConfig.default_step_m
    truth.stride_length = float(world.ref.step_length[k] * 2)
    truth.user_com.x, truth.user_com.y = map(float, tr.user_com)
    truth.user_com.vx, truth.user_com.vy = (0.0, 0.0) if standing else tuple(map(float, tr.user_v))
    truth.left_leg.x, truth.left_leg.y = map(float, tr.legs[0])
    truth.right_leg.x, truth.right_leg.y = map(float, tr.legs[1])
    truth.robot.x, truth.robot.y, truth.robot.theta = map(float, tr.robot_pose)
    rp = tr.reference_pose
    truth.reference_rollator.x, truth.reference_rollator.y, truth.reference_rollator.theta = map(float, rp)
    truth.reference_coupling.separation = float(tr.reference_separation_m)
    truth.reference_coupling.bearing = float(world.ref.bearing[tick.k])
    return truth
