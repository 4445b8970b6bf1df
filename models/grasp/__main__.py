"""`python -m models.grasp summary`: each network's layers, parameters and multiply-adds."""
from __future__ import annotations

import argparse

from .inference import NETWORKS, build_network
from .summary import count_macs, layer_table, parameter_count


def summary(with_width: bool) -> None:
    for name in NETWORKS:
        model = build_network(name, with_width=with_width)
        heads = "four heads (quality, cos 2θ, sin 2θ, width)" if with_width else "three heads (quality, cos 2θ, sin 2θ)"
        print(f"\n== {name} ({type(model).__name__}), {heads}")
        print(f"{'layer':<14}{'type':<22}{'output shape':<18}{'parameters':>10}")
        print(f"{'input':<14}{'':<22}{str((1, 300, 300)):<18}{0:>10}")
        for layer, kind, shape, params in layer_table(model):
            print(f"{layer:<14}{kind:<22}{str(shape):<18}{params:>10}")
        macs = sum(count_macs(model).values())
        print(f"total parameters {parameter_count(model):,}; {macs / 1e9:.3f} G multiply-adds "
              f"({2 * macs / 1e9:.3f} GFLOPs) per 300x300 image")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m models.grasp")
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("summary", help="print each network's layers, parameter count and multiply-adds")
    s.add_argument("--heads", type=int, choices=(3, 4), default=4,
                   help="4: chapter 2 (with the width head, Table 2.1's 78,820); 3: the log version")
    args = ap.parse_args(argv)
    if args.command == "summary":
        summary(with_width=args.heads == 4)


if __name__ == "__main__":
    main()
