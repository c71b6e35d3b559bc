"""The lifecycle every service shares: `hilo <service> --config FILE [--set key=value]`.

Typed configuration printed at start, logging, a liveliness token, a Health message once a second,
clean shutdown on SIGINT/SIGTERM. A service subclasses `Service`: it declares its subscriptions and
publishers in `start()`, does periodic work in `tick()`, and keeps its algorithms elsewhere."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import ClassVar

from hilo.core import config as configlib
from hilo.core import keys
from hilo.core import messages as m
from hilo.core.bus import Bus, BusConfig
from hilo.core.signals import on_stop_signals

log = logging.getLogger(__name__)


@dataclass
class ServiceConfig:
    robot: str = "walker1"
    bus: BusConfig = field(default_factory=BusConfig)
    log_level: str = "INFO"
    #: Seconds between Health messages.
    health_period_s: float = 1.0


class Service:
    name: ClassVar[str] = "service"
    config_type: ClassVar[type[ServiceConfig]] = ServiceConfig
    #: Command-line flags for the string settings one reaches for first: {"base": "base"} makes
    #: `--base reference` the same as `--set base="reference"` (given before any --set, which wins).
    cli_options: ClassVar[dict[str, str]] = {}
    #: Seconds between tick() calls; None: no periodic work (an instance may set its own).
    tick_period_s: float | None = None

    def __init__(self, config: ServiceConfig, bus: Bus):
        self.config = config
        self.bus = bus
        self.counters = bus.counters
        self.stop_event = threading.Event()

    def key(self, topic: str) -> str:
        return keys.key(self.config.robot, topic)

    def start(self) -> None:
        """Declare subscriptions and publishers."""

    def tick(self, now: float) -> None:
        """Periodic work, every tick_period_s (monotonic seconds)."""

    def health_state(self) -> tuple[int, str]:
        return m.health_pb2.SERVICE_STATE_OK, ""

    def stop(self) -> None:
        """Release what start() took; the bus is closed after this."""

    def request_stop(self) -> None:
        self.stop_event.set()


def argument_parser(name: str, description: str = "") -> argparse.ArgumentParser:
    # the command as typed (`hilo sim walker`, set by hilo.cli), else the service's name
    prog = sys.argv[0] if sys.argv and sys.argv[0].startswith("hilo ") else f"hilo {name}"
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--config", help="TOML configuration file")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one configuration value (TOML literal), e.g. --set robot=walker2",
    )
    return p


def setup_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def load_service_config(cls: type[Service], argv: list[str] | None) -> ServiceConfig:
    p = argument_parser(cls.name, (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else "")
    for flag, key in cls.cli_options.items():
        p.add_argument(f"--{flag}", dest=f"opt_{flag}", metavar="VALUE", help=f'= --set {key}="VALUE"')
    args = p.parse_args(argv)
    sets = [
        f"{key}={json.dumps(getattr(args, f'opt_{flag}'))}"  # a JSON string is a TOML basic string
        for flag, key in cls.cli_options.items()
        if getattr(args, f"opt_{flag}") is not None
    ]
    try:
        cfg = configlib.load(cls.config_type, args.config, sets + args.sets)
    except configlib.ConfigError as e:
        raise BadConfiguration(cls.name, e) from None
    if not (math.isfinite(cfg.health_period_s) and cfg.health_period_s > 0):
        # 0 sent 48,000 health messages in 2 s on a busy core; nan spun a core and sent none
        raise BadConfiguration(
            cls.name, f"health_period_s = {cfg.health_period_s!r} must be positive and finite"
        )
    if not isinstance(logging.getLevelName(str(cfg.log_level).upper()), int):
        raise BadConfiguration(cls.name, f"log_level = {cfg.log_level!r}: DEBUG, INFO, WARNING or ERROR")
    return cfg


class BadConfiguration(SystemExit):
    """A service that cannot start with its configuration: says why on stderr, in one line, and exits
    2, as argparse does on a usage error, so that `hilo launch` does not restart what cannot start."""

    def __init__(self, service: str, detail: object):
        self.message = f"hilo {service}: bad configuration: {detail}"
        print(self.message, file=sys.stderr)
        super().__init__(2)

    def __str__(self) -> str:
        return self.message


def run(cls: type[Service], argv: list[str] | None = None, config: ServiceConfig | None = None) -> int:
    """Run a service until SIGINT/SIGTERM or until it asks to stop; returns the exit code."""
    cfg = config or load_service_config(cls, argv)
    try:
        keys.check_robot(cfg.robot)  # every key is built from it: checked at the first, it was a traceback
    except ValueError as e:
        raise BadConfiguration(cls.name, e) from None
    setup_logging(cfg.log_level)
    log.info("hilo %s starting with configuration:\n%s", cls.name, configlib.dump(cfg))
    bus = Bus(cfg.bus, cfg.robot, cls.name)
    svc = cls(cfg, bus)

    first_signal: list[float] = []

    def on_signal(name: str) -> None:
        # A second signal a second or more after the first: that stop is stuck (a tick that blocks), and
        # the sender asks again: go now. Not one right after it (`pkill -f hilo` and the launcher both
        # sending SIGTERM), which must not cut drive's ramp to standstill short.
        if first_signal and time.monotonic() - first_signal[0] >= 1.0:
            log.error("hilo %s: %s again while stopping: exiting at once", cls.name, name)
            os._exit(1)
        if not first_signal:
            first_signal.append(time.monotonic())
        log.info("hilo %s: %s, stopping", cls.name, name)
        svc.request_stop()

    on_stop_signals(on_signal)
    health_pub = bus.publisher(keys.health(cfg.robot, cls.name), m.Health)
    code = 0
    try:
        svc.start()
        bus.declare_alive()
        next_health = time.monotonic()
        next_tick = time.monotonic()
        while not svc.stop_event.is_set():
            now = time.monotonic()
            if svc.tick_period_s is not None and now >= next_tick:
                svc.tick(now)
                next_tick += svc.tick_period_s
                if next_tick < now:  # fell behind: skip, do not burst
                    next_tick = now + svc.tick_period_s
            if now >= next_health:
                state, detail = svc.health_state()
                health_pub.put(svc.counters.health(state, detail))
                next_health = now + cfg.health_period_s
            wake = next_health if svc.tick_period_s is None else min(next_health, next_tick)
            svc.stop_event.wait(max(0.0, wake - time.monotonic()))
    except Exception:
        log.exception("hilo %s failed", cls.name)
        code = 1
    finally:
        try:
            svc.stop()
        finally:
            bus.close()
    log.info("hilo %s stopped", cls.name)
    return code
