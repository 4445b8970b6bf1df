"""The dataflow graph of the key and process tables: printed, and drawn as a PNG.

    python -m schemas.graph                  print it and draw docs/dataflow.png
    python -m schemas.graph --png FILE       draw it there
    python -m schemas.graph --no-png         print only
    python -m schemas.graph --dot            print it in graphviz's language

Per key: who publishes it and who subscribes to it (conditional ones with the setting that chooses
them); then per process: what it publishes and subscribes. Where graphviz's `dot` is installed it
draws the PNG; otherwise matplotlib does: it lays the processes out in
layers by pipeline order (longest path over the forward edges of PIPELINE), each topic just right of
its publisher; a dashed edge is conditional, an orange one runs back up the pipeline. The recorder
and the Foxglove bridge, which take every recorded key, and the health and liveliness keys of every
process, are named but not drawn edge by edge; the harness (sim/eval_*, tests) is left out.
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
from pathlib import Path

from . import keys, processes

ROOT = Path(__file__).resolve().parent.parent
PNG = ROOT / "docs" / "dataflow.png"
# the order data flows in: an edge from a later process to an earlier one is a feedback edge
PIPELINE = (keys.OPERATOR, "plant", "can_bridge", "perception", "counting",
            "clustering", "rendering", "grasp", "coordinator", "trajectory", "viz")


def _who(key: keys.Key, names: tuple[str, ...]) -> str:
    out = []
    for name in names:
        shown = "every process" if name == keys.EVERY else name
        when = key.condition(name)
        out.append(f"{shown} (if {when})" if when else shown)
    return ", ".join(out) or "-"


def _as_subscriber(key: keys.Key, name: str) -> str:
    when = key.condition(name)
    return f"{key.name} (if {when})" if when else key.name


def text() -> str:
    lines = ["key table (schemas/keys.py): publishers -> subscribers", ""]
    for key in keys.KEYS.values():
        lines.append(f"{key.name}  [{key.kind}] {key.expr}  {key.msgtype or '(token)'}")
        lines.append(f"    published by  {_who(key, key.publishers)}")
        named = _who(key, tuple(s for s in key.subscribers if s not in keys.WILDCARD))
        if key.recorded and key.kind == "topic":   # the table adds them to every recorded topic
            named = ("" if named == "-" else named + " + ") + ", ".join(keys.WILDCARD) + " (loader/**)"
        lines.append(f"    subscribed by {named}")
    clock = keys.lookup("sim_clock").condition(keys.EVERY)
    lines += ["", "process table (schemas/processes.py): module, profiles, restart, needs",
              f"(every process also follows sim_clock if {clock})", ""]
    for p in processes.PROCESSES.values():
        needs = list(p.needs) + [f"{n} (if {why})" for n, why in p.needs_when]
        lines.append(f"{p.name}  python -m {p.module}  profiles: {', '.join(p.profiles) or 'always'}  "
                     f"restart: {p.restart}")
        if needs:
            lines.append(f"    needs       {', '.join(needs)}")
        lines.append(f"    publishes   {', '.join(k.name for k in processes.publishes(p.name)) or '-'}")
        if p.name in keys.WILDCARD:
            subscribed = "loader/** (keeps the recorded keys)"
        else:
            subscribed = ", ".join(_as_subscriber(k, p.name) for k in processes.subscribes(p.name)
                                   if p.name in k.subscribers) or "-"
        lines.append(f"    subscribes  {subscribed}")
        lines.append(f"    inputs from {', '.join(processes.upstream(p.name)) or '-'}")
    orphans = [k.name for k in keys.KEYS.values() if not k.publishers]
    if orphans:
        lines += ["", f"keys without a publisher: {', '.join(orphans)}"]
    return "\n".join(lines)


def _edges() -> list[tuple[str, str, str, bool]]:
    """(publisher, key, subscriber, conditional) for the drawn topics."""
    edges = []
    for key in keys.KEYS.values():
        if key.kind != "topic":
            continue
        for pub in key.publishers:
            for sub in key.subscribers:
                if sub in PIPELINE:
                    edges.append((pub, key.name, sub, bool(key.condition(sub) or key.condition(pub))))
    return edges


SPACING = 3.0   # drawing units between two layers


def layers() -> dict[str, int]:
    """Each drawn process's layer: the longest path to it over forward edges of PIPELINE."""
    order = {name: i for i, name in enumerate(PIPELINE)}
    layer = {name: 0 for name in PIPELINE}
    for name in PIPELINE:   # PIPELINE is a topological order of the forward edges
        for pub, _key, sub, _c in _edges():
            if sub == name and pub in order and order[pub] < order[sub]:
                layer[name] = max(layer[name], layer[pub] + 1)
    last = max(layer.values()) + 1
    for name in keys.WILDCARD:
        layer[name] = last
    return layer


def dot_source() -> str:
    """The same graph in graphviz's language (drawn with `dot` where it is installed)."""
    out = ["digraph dataflow {", "  rankdir=LR; node [fontsize=10];"]
    for name in list(PIPELINE) + list(keys.WILDCARD):
        shape = "box, style=dashed" if name in (keys.HARNESS, keys.OPERATOR) else "box, style=bold"
        out.append(f'  "{name}" [shape={shape}];')
    for key in keys.KEYS.values():
        if key.kind != "topic":
            continue
        color = ', style=filled, fillcolor="mistyrose"' if not key.publishers else ""
        out.append(f'  "key:{key.name}" [label="{key.name}", shape=ellipse, fontsize=8{color}];')
        for pub in key.publishers:
            out.append(f'  "{pub}" -> "key:{key.name}"{" [style=dashed]" if key.condition(pub) else ""};')
        for sub in key.subscribers:
            if sub not in keys.WILDCARD and sub != keys.EVERY:
                out.append(f'  "key:{key.name}" -> "{sub}"{" [style=dashed]" if key.condition(sub) else ""};')
    out.append("}")
    return "\n".join(out) + "\n"


def draw(path: Path) -> Path:
    """graphviz's dot where it is installed, else matplotlib's layered drawing."""
    dot = shutil.which("dot")
    if dot:
        path.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([dot, "-Tpng", "-o", str(path)], input=dot_source(), text=True, check=True)
        return path
    return draw_matplotlib(path)


def draw_matplotlib(path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch

    layer = layers()
    columns: dict[int, list[str]] = {}
    for name in list(PIPELINE) + list(keys.WILDCARD):
        columns.setdefault(layer[name], []).append(name)
    height = 12.0
    pos: dict[str, tuple[float, float]] = {}
    last = max(layer.values())
    for col, names in columns.items():
        x = col * SPACING + (2.0 if col == last else 0.0)   # the wide boxes of the wildcard column
        for i, name in enumerate(names):
            y = height * (1 - (i + 1) / (len(names) + 1))
            if len(names) == 1:   # zigzag: a straight run would pass through the keys between
                y += 1.2 if col % 2 else -1.2
            pos[name] = (x, y)
    # topics: just right of their (first) drawn publisher, ordered by its height; one put only by the
    # harness just left of its first subscriber; one without a publisher in a column of its own
    gaps: dict[float, list[keys.Key]] = {}
    topics = [k for k in keys.KEYS.values() if k.kind == "topic"]
    for key in topics:
        drawn = [p for p in key.publishers if p in pos]
        readers = [s for s in key.subscribers if s in PIPELINE]
        if drawn:
            x = layer[drawn[0]] * SPACING + SPACING / 2
        elif key.publishers and readers:
            x = layer[readers[0]] * SPACING - SPACING / 2
        elif key.publishers:
            continue   # put and read only by the harness
        else:
            x = (last + 1) * SPACING + 2.0
        gaps.setdefault(x, []).append(key)
    for x, group in gaps.items():
        group.sort(key=lambda k: -max((pos[p][1] for p in k.publishers if p in pos), default=0))
        for i, key in enumerate(group):
            y = height * (1 - (i + 0.5) / len(group))
            near = [py for name, (px, py) in pos.items() if ":" not in name and abs(px - x) < SPACING * 0.6]
            for py in near:   # not on top of a process's box
                if abs(py - y) < 0.6:
                    y = py + (0.6 if y >= py else -0.6)
            pos["key:" + key.name] = (x, y)
    topics = [k for k in topics if "key:" + k.name in pos]

    fig, ax = plt.subplots(figsize=(20, 11), dpi=72)
    ax.set_axis_off()

    def arrow(a, b, style, color, rad=0.0, width=0.8):
        ax.add_patch(FancyArrowPatch(a, b, arrowstyle="-|>", mutation_scale=8, linewidth=width,
                                     linestyle=style, color=color, alpha=0.7, shrinkA=14, shrinkB=14,
                                     connectionstyle=f"arc3,rad={rad}"))

    for key in topics:
        kx, ky = pos["key:" + key.name]
        for pub in key.publishers:
            if pub in pos:
                arrow(pos[pub], (kx, ky), "--" if key.condition(pub) else "-", "tab:blue")
        for sub in key.subscribers:
            if sub not in PIPELINE:
                continue
            back = pos[sub][0] <= kx
            arrow((kx, ky), pos[sub], "--" if key.condition(sub) else "-",
                  "tab:orange" if back else "tab:green", rad=0.35 if back else 0.0)
    for key in topics:
        kx, ky = pos["key:" + key.name]
        label = key.name + (" -> every process" if keys.EVERY in key.subscribers else "")
        if key.publishers and not any(p in pos for p in key.publishers):
            label += f" (from {', '.join(key.publishers)})"
        color = "mistyrose" if not key.publishers else "white"
        ax.text(kx, ky, label, ha="center", va="center", fontsize=7.5,
                bbox=dict(boxstyle="round,pad=0.2", fc=color, ec="grey", lw=0.5))
    for name in list(PIPELINE) + list(keys.WILDCARD):
        x, y = pos[name]
        external = name == keys.OPERATOR
        wildcard = name in keys.WILDCARD
        label = name + ("\n(every recorded key)" if wildcard else "")
        ax.text(x, y, label, ha="center", va="center", fontsize=10, fontweight="bold",
                bbox=dict(boxstyle="round,pad=0.4", lw=1,
                          fc="whitesmoke" if external else ("lightyellow" if wildcard else "lightsteelblue"),
                          ec="grey" if external else "black"))
    xs = [p[0] for p in pos.values()]
    ax.set_xlim(min(xs) - 1.2, max(xs) + 1.2)
    ax.set_ylim(-0.6, height + 0.4)
    orphans = [k.name for k in topics if not k.publishers]
    ax.set_title("Dataflow of the stack (schemas/keys.py, schemas/processes.py; python -m schemas.graph)\n"
                 "green: down the pipeline, orange: back up it, dashed: chosen by a setting"
                 + (f"; red keys have no publisher: {', '.join(orphans)}" if orphans else ""),
                 fontsize=11)
    ax.text(min(xs) - 1.0, -0.4, "not drawn: every process answers loader/health/<name> and holds "
            "loader/alive/<name>; every process follows sim_clock when [clock] source = 'sim'; the harness "
            "(sim/eval_*, tests) puts sim_command and cycle_control and reads the truth, events and inventory",
            fontsize=8, color="dimgrey")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m schemas.graph", description=__doc__.splitlines()[0])
    ap.add_argument("--png", type=Path, default=PNG, help=f"where to draw it (default {PNG.relative_to(ROOT)})")
    ap.add_argument("--no-png", action="store_true", help="print only")
    ap.add_argument("--dot", action="store_true", help="print the graph in graphviz's language only")
    args = ap.parse_args(argv)
    if args.dot:
        print(dot_source(), end="")
        return
    print(text())
    if not args.no_png:
        print(f"\ndrew {draw(args.png)} with {'graphviz' if shutil.which('dot') else 'matplotlib'}")


if __name__ == "__main__":
    main()
