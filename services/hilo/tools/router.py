"""`hilo router`: the Zenoh router of one machine, on loopback, no multicast.

Peers find each other through it; `hilo launch` starts it first. Stops on SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import logging

from hilo.core.bus import BadBusConfig, BusOpenError, init_logging, open_router
from hilo.core.cli_args import UsageError
from hilo.core.signals import stop_event_on_signals

log = logging.getLogger(__name__)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hilo router", description=__doc__)
    p.add_argument("--listen", action="append", default=[], help="endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--config", default="router.json5", help="Zenoh JSON5 config (deploy/zenoh/...)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    init_logging("error")
    stop = stop_event_on_signals()
    where = ", ".join(args.listen) or args.config
    try:
        session = open_router(args.listen, args.config)
    except (BadBusConfig, FileNotFoundError) as e:  # an endpoint written wrong, no config: exit 2
        raise UsageError(f"cannot open a router on {where}: {e}") from None
    except BusOpenError as e:  # a port in use: it may clear, so exit 1, which `hilo launch` restarts
        log.error("cannot open a router on %s: %s", where, e)
        return 1
    log.info("router %s listening on %s", session.zid(), ", ".join(args.listen) or "the config's endpoints")
    stop.wait()
    session.close()
    return 0
