"""Key expressions: `hilo/<robot>/<topic>`. The only place that writes key strings; everything else
calls these helpers. Topics are nouns of what the message is, not of who sends it."""

from __future__ import annotations

import re

from google.protobuf.message import Message

from hilo.core import messages as m

PREFIX = "hilo"

SCAN = "scan"
HUMAN = "human"
FORECAST = "forecast"
CMD = "cmd"
ODOM = "odom"
ROLLOUTS = "rollouts"
TRANSITIONS = "transitions"
EMG_RAW = "emg/raw"
EMG_ENVELOPE = "emg/envelope"
JOINT = "joint"
TORQUE = "torque"
WEIGHTS = "weights"  # weights/<model>
TRUTH = "truth"  # truth/<what>
HEALTH = "health"  # health/<service>
ALIVE = "alive"  # alive/<service>

#: The message type each topic carries; a `/*` topic takes one more chunk.
TOPIC_TYPES: dict[str, type[Message]] = {
    SCAN: m.LaserScan,
    HUMAN: m.HumanState,
    FORECAST: m.HumanForecast,
    CMD: m.VelocityCommand,
    ODOM: m.Odometry,
    ROLLOUTS: m.Rollouts,
    TRANSITIONS: m.Transition,
    EMG_RAW: m.EmgRawBlock,
    EMG_ENVELOPE: m.EmgEnvelope,
    JOINT: m.JointState,
    TORQUE: m.TorqueCommand,
    WEIGHTS + "/*": m.ModelWeights,
    TRUTH + "/*": m.SimTruth,
    HEALTH + "/*": m.Health,
}

MODELS = ("humim", "coupling", "policy", "assist_policy")

#: Topics that command actuators: `drive` turns what arrives on them into motor commands. A replay
#: leaves them out unless asked (`hilo play --allow-commands`).
ACTUATOR_COMMANDS = (CMD, TORQUE)

_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


def _check_chunk(what: str, value: str) -> str:
    if not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} must be letters, digits, '_' or '-'")
    return value


def check_robot(robot: str) -> str:
    """`robot` if it is a valid robot id (one key chunk); ValueError saying why otherwise."""
    return _check_chunk("robot id", robot)


def key(robot: str, topic: str) -> str:
    """`hilo/<robot>/<topic>` for a known topic (or `weights/<model>`, `truth/<what>`, ...)."""
    _check_chunk("robot id", robot)
    if type_for_topic(topic) is None:
        raise ValueError(f"unknown topic {topic!r}; known: {sorted(TOPIC_TYPES)}")
    return f"{PREFIX}/{robot}/{topic}"


def weights(robot: str, model: str) -> str:
    return key(robot, f"{WEIGHTS}/{_check_chunk('model', model)}")


def truth(robot: str, what: str) -> str:
    return key(robot, f"{TRUTH}/{_check_chunk('truth', what)}")


def health(robot: str, service: str) -> str:
    return key(robot, f"{HEALTH}/{_check_chunk('service', service)}")


def alive(robot: str, service: str) -> str:
    return f"{PREFIX}/{_check_chunk('robot id', robot)}/{ALIVE}/{_check_chunk('service', service)}"


def robot_all(robot: str) -> str:
    """Everything of one robot, as a monitor attaches: `hilo/<robot>/**`."""
    return f"{PREFIX}/{_check_chunk('robot id', robot)}/**"


def alive_all(robot: str = "*") -> str:
    return f"{PREFIX}/{robot}/{ALIVE}/*"


def split(k: str) -> tuple[str, str]:
    """(robot, topic) of a concrete key; ValueError for a key outside hilo's space."""
    parts = k.split("/", 2)
    if len(parts) != 3 or parts[0] != PREFIX:
        raise ValueError(f"{k!r} is not a hilo key (hilo/<robot>/<topic>)")
    return parts[1], parts[2]


def type_for_topic(topic: str) -> type[Message] | None:
    t = TOPIC_TYPES.get(topic)
    if t is not None:
        return t
    head, _, tail = topic.partition("/")
    if tail and "/" not in tail:
        return TOPIC_TYPES.get(head + "/*")
    return None


def type_for_key(k: str) -> type[Message] | None:
    """The message type a concrete key carries, or None if it is not one of hilo's keys."""
    try:
        _, topic = split(k)
    except ValueError:
        return None
    return type_for_topic(topic)


def is_weights(k: str) -> bool:
    """Whether a concrete key carries model weights (`hilo/<robot>/weights/<model>`)."""
    try:
        _, topic = split(k)
    except ValueError:
        return False
    return topic.startswith(WEIGHTS + "/")


def is_actuator_command(k: str) -> bool:
    """Whether a concrete key is one that `drive` acts on (`hilo/<robot>/cmd`, `hilo/<robot>/torque`)."""
    try:
        _, topic = split(k)
    except ValueError:
        return False
    return topic in ACTUATOR_COMMANDS
