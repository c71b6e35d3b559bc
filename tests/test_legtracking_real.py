"""The leg tracker on the real outdoor person-following recording, against the hand annotation."""

from __future__ import annotations

import numpy as np
import pytest

from hilo.data.legtracker import followed_person_id, load_annotations, load_scans
from hilo.sensing import eval_tracking


def test_annotation_matching(shared_data):
    d = shared_data / "legtracker"
    rec = load_scans(d / "person_following_outdoor_1_part1_scans.npz")
    truth = d / "person_following_outdoor_1_part1_ground_truth.csv"
    assert followed_person_id(truth) == 2
    ann = load_annotations(truth, rec.bag_time_s, 2)
    assert ann.scan_index.size == 3334 and ann.unmatched_count == 0
    assert np.all(np.diff(ann.scan_index) > 0)  # one scan per annotation


@pytest.mark.slow  # ~6 s of CPU: the whole recording through the tracker and the baseline
def test_report_split_meets_targets(shared_data, json_line):
    d = shared_data / "legtracker"
    argv = [
        "--scans",
        str(d / "person_following_outdoor_1_part1_scans.npz"),
        "--truth",
        str(d / "person_following_outdoor_1_part1_ground_truth.csv"),
        "--split",
        "report",
        "--json",
    ]
    assert eval_tracking.main(argv) == 0
    m = json_line()["metrics"]
    tr, base = m["tracker"], m["nearest_cluster"]
    assert tr["tracked_frac"] >= 0.97
    assert tr["position_rmse_m"] <= 0.09
    assert tr["tracked_frac"] > base["tracked_frac"]
    assert tr["position_rmse_m"] < base["position_rmse_m"]
    assert tr["position_rmse_all_m"] < base["position_rmse_all_m"]
