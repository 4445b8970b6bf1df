"""Write scene files: python -m sim.scenes [--config N --attempt K --seed S | --random S] [-o FILE]
With no arguments, regenerates the committed sim/scenes/data/ files (Table 4.3 attempt 0 seed 0,
and random scenes 0-2)."""
import argparse
import sys

from . import DATA_DIR, random_scene, scene_to_json, table43_scene, templates


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m sim.scenes", description=__doc__)
    parser.add_argument("--config")
    parser.add_argument("--attempt", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--random", type=int, metavar="SEED")
    parser.add_argument("-o", "--output")
    args = parser.parse_args(argv)
    if args.config is None and args.random is None:
        DATA_DIR.mkdir(exist_ok=True)
        for number in templates():
            (DATA_DIR / f"table43_{number:02d}.json").write_text(
                scene_to_json(table43_scene(number, 0, 0)) + "\n")
        for seed in range(3):
            (DATA_DIR / f"random_{seed}.json").write_text(scene_to_json(random_scene(seed)) + "\n")
        print(f"wrote {DATA_DIR}")
        return
    scene = random_scene(args.random) if args.random is not None else table43_scene(
        args.config, args.attempt, args.seed)
    text = scene_to_json(scene) + "\n"
    if args.output:
        with open(args.output, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main()
