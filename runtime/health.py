"""Who is up: liveliness and health counters of the stack's services.

    python -m runtime.health            table of every live service and its counters
    python -m runtime.health perception exit 0 if perception is live and healthy (compose healthcheck)
"""
from __future__ import annotations

import argparse
import sys
import time

from schemas import codec, keys

from . import config as cfg
from .session import open_session


def live_services(session, timeout: float = 1.0, settle_s: float = 3.0) -> list[str]:
    """Names with a liveliness token. A session just opened has not met every peer yet, so one
    query can miss some (2, 4 and 2 of 10 in three calls): query until two answers in a row
    agree, or `settle_s` has passed, and keep every name seen."""
    prefix = keys.lookup("alive").format(service="")
    names: set[str] = set()
    previous = None
    began = time.monotonic()
    while True:
        found = {str(reply.ok.key_expr)[len(prefix):]
                 for reply in session.liveliness().get(prefix + "*", timeout=timeout) if reply.ok is not None}
        names |= found
        if (found and found == previous) or time.monotonic() - began > settle_s:
            return sorted(names)
        previous = found
        time.sleep(0.2)


def health(session, service: str, timeout: float = 2.0):
    key = keys.lookup("health")
    for reply in session.get(key.format(service=service), timeout=timeout):
        if reply.ok is not None:
            return codec.decode(reply.ok.payload.to_bytes(), key.msgtype)
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m runtime.health", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("services", nargs="*", help="check only these (exit 0 if every one is live and ok)")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    settings = cfg.zenoh_settings(cfg.load_file(), "health")
    with open_session(settings) as session:
        names = args.services or live_services(session)
        ok = True
        print(f"{'service':<16} {'status':<9} {'in':>8} {'out':>8} {'malformed':>9} {'errors':>6} {'last ms':>8}")
        for name in names:
            h = health(session, name)
            if h is None:
                ok = False
                print(f"{name:<16} {'DOWN':<9}")
                continue
            ok &= h.status == "ok"
            print(f"{name:<16} {h.status:<9} {h.messages_in:>8} {h.messages_out:>8} {h.malformed:>9} "
                  f"{h.errors:>6} {h.last_processing_ms:>8.1f}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
