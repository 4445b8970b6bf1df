"""Run a Zenoh router from a json5 file in a Python process (where zenohd is not installed).

    python -m runtime.router config/router/router.json5 [--listen tcp/127.0.0.1:7447]
        [--credentials path/to/credentials.txt]

Relative paths inside the file (the credentials dictionary) resolve against the file's folder.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path

import zenoh


def router_config(path: Path, listen: list[str] | None = None, credentials: str | None = None) -> zenoh.Config:
    if not path.is_file():
        raise SystemExit(f"router: configuration file {path} not found")
    cwd = os.getcwd()
    os.chdir(path.parent)  # the dictionary file is named relative to the router file
    try:
        conf = zenoh.Config.from_file(str(path.name))
        if credentials:
            conf.insert_json5("transport/auth/usrpwd/dictionary_file",
                              json.dumps(str(Path(cwd, credentials).resolve())))
        else:
            current = json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file"))
            if current:
                conf.insert_json5("transport/auth/usrpwd/dictionary_file",
                                  json.dumps(str((path.parent / current).resolve())))
    finally:
        os.chdir(cwd)
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    return conf


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="router", description=__doc__.splitlines()[0])
    parser.add_argument("config", type=Path)
    parser.add_argument("--listen", action="append")
    parser.add_argument("--credentials")
    args = parser.parse_args(argv)
    conf = router_config(args.config, args.listen, args.credentials)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with zenoh.open(conf) as session:
        print(json.dumps({"router": str(session.info.zid()), "config": str(args.config)}), flush=True)
        while not stop.wait(0.2):
            pass
    sys.exit(0)


if __name__ == "__main__":
    main()
