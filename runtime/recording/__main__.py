"""Recording tools.

    python -m runtime.recording info REC                      # topics, counts, time span
    python -m runtime.recording recover IN.mcap OUT.mcap      # after a kill -9: up to the last chunk
    python -m runtime.recording replay REC [--speed 1.0 | --fast] [--keys 'loader/perception/**' ...]

REC is one .mcap file or a directory of rotated files.
"""
from __future__ import annotations

import argparse
import collections
import sys

from runtime import config as cfg
from runtime.session import open_session

from .reading import read, recover
from .replay import replay


def _info(args) -> int:
    counts = collections.Counter()
    sizes = collections.Counter()
    types = {}
    first = last = None
    for m in read(args.recording):
        counts[m.topic] += 1
        sizes[m.topic] += len(m.data)
        types[m.topic] = m.msgtype
        first = m.log_time if first is None else min(first, m.log_time)
        last = m.log_time if last is None else max(last, m.log_time)
    span = (last - first) / 1e9 if counts else 0.0
    print(f"{sum(counts.values())} messages on {len(counts)} keys over {span:.3f} s")
    for topic in sorted(counts):
        print(f"  {topic:40s} {counts[topic]:7d}  {sizes[topic] / 1e6:10.3f} MB  {types[topic]}")
    return 0


def _recover(args) -> int:
    result = recover(args.source, args.target, compression=args.compression)
    state = "complete file" if result.chunks_ok else "stopped at a torn record"
    print(f"recovered {result.messages} messages into {args.target} ({state}: {result.reason})")
    return 0


def _replay(args) -> int:
    doc = cfg.load_file(args.config)
    session = open_session(cfg.zenoh_settings(doc, str(cfg.config_path(args.config))))
    try:
        stats = replay(session, read(args.recording, args.keys), speed=None if args.fast else args.speed,
                       wait_s=args.wait)
    finally:
        session.close()
    print(f"published {stats.published} messages in {stats.duration_s:.3f} s"
          + (f" ({stats.skipped} on keys not in the table skipped)" if stats.skipped else ""))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m runtime.recording", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="what a recording holds")
    p.add_argument("recording")
    p.set_defaults(run=_info)
    p = sub.add_parser("recover", help="rebuild a readable file from one without footer")
    p.add_argument("source")
    p.add_argument("target")
    p.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    p.set_defaults(run=_recover)
    p = sub.add_parser("replay", help="publish a recording back onto Zenoh")
    p.add_argument("recording")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, help="multiple of recorded speed")
    pace.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument("--keys", nargs="+", help="key-expression filters, e.g. 'loader/perception/**'")
    p.add_argument("--wait", type=float, default=2.0, help="seconds to wait for subscribers")
    p.add_argument("--config", help="deployment file for the Zenoh settings")
    p.set_defaults(run=_replay)
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (FileNotFoundError, ValueError, cfg.ConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
