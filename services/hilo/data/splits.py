"""The project's one split of the 20 walking mocap trials (`walking/pelvis_csv/` names), by subject.

A model that has seen one walk of a subject predicts that subject's other walks far better than a new
person's: split by trial alone, the intention models' held-out gain over constant velocity came from
two test walks whose subject they had trained on (HuMIM's test ADE 0.59 cm on them against constant
velocity's 1.85; -4.2 % against constant velocity on the other eight). So trials that may share a
subject form a group (`SUBJECT_GROUPS`), and a group lies on one side of every split. The C3D samples
name no subjects; the groups are read from their folders' readme files (`walking/c3d/*/- readme.txt`):
one session's repeated walks, two walks of one lab's sample recorded minutes apart, one lab's trial
and its reprocessed copy. A trial in no group is its own subject (each of sample_00's three is another
vendor's sample).

Two sets are held out, and every model is kept off both and off their subjects, so that no evaluation
runs a model on a subject it (or a model feeding it) trained on:

- `FOLLOWING_TEST`: the closed-loop following evaluation's trials (one per lab where a lab has
  several, the two longest included). The policy never trains on them or their subjects, and neither
  do the intention models, whose forecasts the planner uses on them.
- `INTENTION_TEST`: further trials held out of the intention models, for their open-loop forecast
  errors: the other walks of the following trials' subjects, and trials of two more labs.

The intention models report on both sets; `INTENTION_VAL` picks their epoch (subjects of neither).
"""

from __future__ import annotations

#: Trials that may share a subject (see the module docstring); every other trial is a subject alone.
SUBJECT_GROUPS: tuple[tuple[str, ...], ...] = (
    # sample_03's readme: "a normal adult gait trial" and the same trial's processed output copied
    # with a non-zero start time; their sampling rates differ, but one subject cannot be ruled out
    ("sample_03__gait-pig-nz", "sample_03__gait-raw"),
    # sample_25: two "simple walks over the force plates", one Vicon Nexus sample set, one date
    ("sample_25__analogfpscale03", "sample_25__analogfpscale04"),
    # sample_26: Capture0002 and 0003 recorded two minutes apart
    ("sample_26__Capture0002", "sample_26__Capture0003"),
    # sample_26: Walking_Hybrid_1_1 to 1_5, one session of 54 minutes, the walks starting within 3 cm
    # of each other at 1.53-1.66 m/s
    tuple(f"sample_26__Walking_Hybrid_1_{i}" for i in range(1, 6)),
)

FOLLOWING_TEST = (
    "sample_00__Vicon_Motion_Systems__pyCGM2_lower_limb_CGM24_Walking01",
    "sample_04__sub_labels",
    "sample_10__TYPE-3",
    "sample_25__analogfpscale03",
    "sample_26__Walking_Hybrid_1_3",
)


def subject_of(trial: str) -> tuple[str, ...]:
    """The trials that may share `trial`'s subject, itself included."""
    for group in SUBJECT_GROUPS:
        if trial in group:
            return group
    return (trial,)


def with_subjects(trials) -> tuple[str, ...]:
    """`trials` and every other trial of their subjects, in a stable order."""
    out: list[str] = []
    for t in trials:
        out += [s for s in subject_of(t) if s not in out]
    return tuple(out)


#: Kept off the policy's demonstrations: the following trials and their subjects' other walks.
POLICY_HELD_OUT = with_subjects(FOLLOWING_TEST)
INTENTION_TEST = tuple(t for t in POLICY_HELD_OUT if t not in FOLLOWING_TEST) + (
    "sample_09__VER4C3D",
    "sample_32__vicon_zerowire",
)
INTENTION_VAL = (
    "sample_00__Motion_Analysis_Corporation__Walk1",
    "sample_14__sample14",
)
#: Held out of every intention model: its own test trials and the following evaluation's.
INTENTION_HELD_OUT = INTENTION_TEST + FOLLOWING_TEST


def shared_subjects(a, b) -> list[tuple[str, str]]:
    """Pairs (trial of a, trial of b) that may be one subject: empty for a split by subject."""
    return [(x, y) for x in a for y in b if y in subject_of(x)]
