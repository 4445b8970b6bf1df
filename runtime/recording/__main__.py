"""Recording tools.

    python -m runtime.recording info REC                      # topics, counts, time span
    python -m runtime.recording recover IN.mcap OUT.mcap      # after a kill -9: up to the last chunk
    python -m runtime.recording replay REC [--speed 1.0 | --fast] [--keys 'loader/perception/**' ...]

    python -m runtime.recording check recordings/<case>           # run a process-replay case
    python -m runtime.recording make-case recordings/<case> --service services.x --from REC \
        --inputs logs --outputs clusters target_cluster [--mode response|paced] [--limit N]
    python -m runtime.recording make-case recordings/<case>       # regenerate from its own file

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


def _check(args) -> int:
    from .process_replay import load_case, run_case
    result = run_case(load_case(args.case))
    for line in result.differences:
        print(f"  {line}")
    print(f"{args.case}: {'OK' if not result.differences else f'{len(result.differences)} differences'} "
          f"({len(result.run.inputs)} inputs, {len(result.run.produced)} outputs)")
    return 0 if not result.differences else 1


def _make_case(args) -> int:
    import dataclasses
    from pathlib import Path
    from .process_replay import Case, load_case, write_case
    directory = Path(args.case)
    if args.service is None:        # regenerate: same inputs, outputs of the service as it is now
        case = load_case(directory)
        source = directory / (case.recording + ".source")
        case.recording_path.replace(source)
        try:
            toml, n_in, n_out, diffs = write_case(case, source, directory)
        except Exception:
            source.replace(case.recording_path)
            raise
        source.unlink()
    else:
        if not (args.source and args.inputs and args.outputs):
            raise ValueError("a new case needs --from, --inputs and --outputs")
        case = Case(service=args.service, service_name=args.service_name or "",
                    recording=args.recording or f"{directory.name}.mcap", inputs=args.inputs,
                    outputs=args.outputs, mode=args.mode)
        if args.quiet is not None:
            case = dataclasses.replace(case, quiet_s=args.quiet)
        toml, n_in, n_out, diffs = write_case(case, args.source, directory, args.limit)
    print(f"wrote {toml} and {case.recording}: {n_in} inputs, {n_out} outputs")
    if diffs:
        print("note: the service's outputs now differ from those in the source recording:")
        for line in diffs:
            print(f"  {line}")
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
    p = sub.add_parser("check", help="run a process-replay case")
    p.add_argument("case", help="case directory (with case.toml)")
    p.set_defaults(run=_check)
    p = sub.add_parser("make-case", help="create or regenerate a process-replay case")
    p.add_argument("case", help="case directory, e.g. recordings/clustering")
    p.add_argument("--service", help="module run as python -m (new case)")
    p.add_argument("--service-name", help="its liveliness name (default: last part of the module)")
    p.add_argument("--from", dest="source", help="recording to take the inputs from")
    p.add_argument("--inputs", nargs="+", help="input key names")
    p.add_argument("--outputs", nargs="+", help="output key names")
    p.add_argument("--mode", choices=["response", "paced"], default="response")
    p.add_argument("--recording", help="file name of the case MCAP (default <case>.mcap)")
    p.add_argument("--limit", type=int, help="use only the first N input messages")
    p.add_argument("--quiet", type=float, help="seconds to listen for outputs after each input")
    p.set_defaults(run=_make_case)
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (FileNotFoundError, ValueError, RuntimeError, TimeoutError, cfg.ConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
