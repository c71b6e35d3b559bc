"""The project's one split of the 20 walking mocap trials (`walking/pelvis_csv/` names), by trial.

Two sets of five trials are held out, and every model is kept off both, so that no evaluation runs a
model on a trial it (or a model feeding it) trained on:

- `FOLLOWING_TEST`: the closed-loop following evaluation's trials (one per lab where a lab has
  several, the two longest included). The policy never trains on them, and neither do the intention
  models, whose forecasts the planner uses on them.
- `INTENTION_TEST`: further trials held out of the intention models, for their open-loop forecast
  errors (every 4th trial from the 4th, sorted by name, so the set spans several labs and speeds).

The intention models report on both sets (ten held-out trials); `INTENTION_VAL` picks their epoch.
"""

from __future__ import annotations

FOLLOWING_TEST = (
    "sample_00__Vicon_Motion_Systems__pyCGM2_lower_limb_CGM24_Walking01",
    "sample_04__sub_labels",
    "sample_10__TYPE-3",
    "sample_25__analogfpscale03",
    "sample_26__Walking_Hybrid_1_3",
)
INTENTION_TEST = (
    "sample_03__gait-pig-nz",
    "sample_09__VER4C3D",
    "sample_25__analogfpscale04",
    "sample_26__Walking_Hybrid_1_2",
    "sample_32__vicon_zerowire",
)
INTENTION_VAL = (
    "sample_00__Motion_Analysis_Corporation__Walk1",
    "sample_14__sample14",
    "sample_26__Walking_Hybrid_1_4",
)
#: Held out of every intention model: its own test trials and the following evaluation's.
INTENTION_HELD_OUT = INTENTION_TEST + FOLLOWING_TEST
