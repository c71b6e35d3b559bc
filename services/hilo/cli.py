"""`hilo`: one console command, a subcommand per service and per tool.

Subcommands are imported only when called, so `hilo echo` does not pay for torch."""

from __future__ import annotations

import importlib
import sys

# name -> ("module:function [leading args]", one-line help). Two-word names ("eval tracking") are
# matched first.
COMMANDS: dict[str, tuple[str, str]] = {
    "router": ("hilo.tools.router:main", "run the Zenoh router of this machine (loopback)"),
    "list": ("hilo.tools.monitor:main_list", "live keys with their types, rates and services"),
    "echo": ("hilo.tools.monitor:main_echo", "print decoded messages of a key expression"),
    "hz": ("hilo.tools.monitor:main_hz", "rate, jitter and latency per key"),
    "record": ("hilo.tools.record:main", "record key expressions into MCAP"),
    "play": ("hilo.tools.play:main", "replay an MCAP recording onto the bus"),
    "launch": ("hilo.tools.launch:main", "start a manifest's services and supervise them"),
    "demo": ("hilo.tools.demo:main", "the main job: `make demo`"),
    "drive": ("hilo.drive.service:main", "the only process that commands motors (CAN)"),
    "laser": ("hilo.laser.service:main", "the rollator's 2D laser (Hokuyo SCIP 2.0 over USB) to `scan`"),
    "sim laser-device": (
        "hilo.laser.emulator:main",
        "a SCIP 2.0 laser on a pseudo-terminal (prints its tty) to try `hilo laser` on",
    ),
    "sensing": ("hilo.sensing.service:main", "leg tracking and gait analysis: scans to the user's state"),
    "eval tracking": (
        "hilo.sensing.eval_tracking:main",
        "the tracker on a real laser recording (or simulated walks)",
    ),
    "bench sensing": ("hilo.sensing.bench_sensing:main", "time per scan of the tracker, p50/p99"),
    "emg": ("hilo.emg.service:main", "EMG acquisition: raw to the 10 Hz envelope E, %MVC, source health"),
    "sim joint": (
        "hilo.sim.joint:main",
        "the assisted joint's world: arm, subject, raw EMG, ODrive axis on CAN",
    ),
    "assist": ("hilo.assist.service:main", "the assistive policy at 10 Hz on [theta, theta_dot, E_r, E_l]"),
    "learner": ("hilo.learner.service:main", "the learner: PILCO for the joint, publishes policies"),
    "intention": ("hilo.intention.service:main", "HuMIM and coupling forecasts from the tracked user"),
    "train humim": ("hilo.intention.train:main humim", "train HuMIM on the walking trials and ETH/UCY"),
    "train coupling": ("hilo.intention.train:main coupling", "train the coupling forecaster"),
    "eval prediction": ("hilo.intention.eval_prediction:main", "ADE/FDE of HuMIM beside the baselines"),
    "bench intention": ("hilo.intention.bench:main", "time per forecast, p50/p99"),
    "eval pendulum": ("hilo.evaluation.pendulum:main", "PILCO on the pendulum swing-up, per seed"),
    "eval squat": ("hilo.evaluation.squat:main", "PILCO on the paper's two-link squat task"),
    "eval assist": ("hilo.evaluation.assist:main", "the paper's assist experiment in simulation"),
    "bench pilco": ("hilo.evaluation.bench_pilco:main", "seconds per PILCO iteration, model and policy"),
    "planner": ("hilo.planner.service:main", "the policy-sampling MPC: forecasts to velocity commands"),
    "train policy": ("hilo.planner.train_policy:main", "imitation training of the policy (and --table1)"),
    "eval following": (
        "hilo.planner.eval_following:main",
        "closed loop in simulation, every mode, like Table II",
    ),
    "eval base-response": (
        "hilo.evaluation.base_response:main",
        "command delay and velocity lag of the base, fitted on a recording",
    ),
    "bench planner": ("hilo.planner.bench_planner:main", "planner tick time against N_s and policy size"),
    "bench chain": (
        "hilo.tools.bench_chain:main",
        "replayed scans through sensing, intention, planner: any lost?",
    ),
    "sim walker": ("hilo.sim.walker:main", "the walker's world: laser, ODrive wheel axes on CAN, truth"),
    "sim odrive": ("hilo.canbus.odrive_emulator:main", "emulated ODrive axes on a CAN bus"),
    "sim gait-fit": ("hilo.algorithms.walker_world.gait:main", "fit the gait model on the mocap trials"),
    "sim plot-walk": ("hilo.algorithms.walker_world.plot:main", "plot a simulated walk and its rollator"),
    "can": ("hilo.canbus.interfaces:main", "`hilo can serve`: the loopback inter-process CAN bus server"),
    "data c3d-summary": ("hilo.data.c3d:main", "what each mocap trial has"),
    "data build-recordings": ("hilo.data.build_recordings:main", "derive the MCAP recordings in recordings/"),
    "data build-demo-walk": ("hilo.data.recordings:main", "derive recordings/ethucy_walk.csv"),
    "bench bus": (
        "hilo.tools.bench_bus:main",
        "round-trip latency, typed layer vs bare Zenoh; recorder rate",
    ),
    "proto": ("hilo.tools.protogen:main", "regenerate the protobuf Python code"),
}


def _table(names: dict[str, str]) -> list[str]:
    width = max(len(n) for n in names)
    return [f"  {n.ljust(width)}  {h}" for n, h in sorted(names.items())]


def _usage() -> str:
    lines = ["usage: hilo COMMAND [ARGS...]", "", "commands:"]
    return "\n".join(lines + _table({n: h for n, (_, h) in COMMANDS.items()}))


def _group_usage(group: str) -> str:
    names = {n: h for n, (_, h) in COMMANDS.items() if n.startswith(group + " ")}
    return "\n".join([f"usage: hilo {group} COMMAND [ARGS...]", "", "commands:", *_table(names)])


def lookup(argv: list[str]) -> tuple[str, str] | None:
    """(command name, "module:function [leading args]") for an argv, two-word names first; None if unknown."""
    for n_words in (2, 1):
        name = " ".join(argv[:n_words])
        if len(argv) >= n_words and name in COMMANDS:
            return name, COMMANDS[name][0]
    return None


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    found = lookup(argv)
    if found is not None:
        name, target = found
        entry, *fixed = target.split()  # "module:function [leading args...]"
        module, func = entry.split(":")
        sys.argv[0] = f"hilo {name}"  # the program name argparse shows where a tool sets none
        from hilo.core.cli_args import UsageError
        from hilo.core.config import ConfigError
        from hilo.data.paths import DataNotFound

        try:
            return int(getattr(importlib.import_module(module), func)(fixed + argv[len(name.split()) :]) or 0)
        except (DataNotFound, ConfigError, UsageError) as e:
            # bad input, said in one line as argparse says it: the shared data absent or incomplete (the
            # set-up's fault), a configuration that does not load (a file, a key, a --set), or what a
            # command found wrong with what it was given past its command line
            print(f"hilo {name}: {e}", file=sys.stderr)
            return 2
    # a group of two-word commands (`hilo bench`, `hilo eval --help`): its commands
    if any(n.startswith(argv[0] + " ") for n in COMMANDS):
        asked = len(argv) > 1 and argv[1] in ("-h", "--help", "help")
        if len(argv) > 1 and not asked:
            print(f"hilo: unknown command {' '.join(argv[:2])!r}", file=sys.stderr)
        print(_group_usage(argv[0]), file=sys.stdout if asked else sys.stderr)
        return 0 if asked else 2
    print(f"hilo: unknown command {' '.join(argv[:2])!r}\n\n{_usage()}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
