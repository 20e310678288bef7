"""Benchmark the model update: ms per gradient step of each method vs its matmul floor (``domino.bench.training``);
prints the table and writes the result as JSON (``--out``)."""

from __future__ import annotations

import argparse
import json

from domino.bench.training import ENV_ID, format_table, run
from domino.utils import atomic_write_text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env", default=ENV_ID, help=f"env id or alias whose dims the model takes (default {ENV_ID})")
    parser.add_argument("--preset", default="mujoco", help="preset of the model and its training (default mujoco)")
    parser.add_argument("--methods", default="vanilla,tmcl,domino", help="comma-separated (default vanilla,tmcl,domino)")
    parser.add_argument("--epochs", type=int, default=2, help="epochs per timed train call (default 2)")
    parser.add_argument("--repeats", type=int, default=3, help="timed train calls, best kept (default 3)")
    parser.add_argument("--episodes", type=int, default=10, help="synthetic episodes of the preset's length (default 10)")
    parser.add_argument("--out", default=None, help="write the result as JSON to this path")
    args = parser.parse_args(argv)
    if min(args.epochs, args.repeats, args.episodes) < 1:
        parser.error(f"--epochs, --repeats and --episodes must be positive, got {args.epochs}, {args.repeats}, "
                     f"{args.episodes}")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    result = run(env=args.env, preset=args.preset, methods=methods, epochs=args.epochs, repeats=args.repeats,
                 episodes=args.episodes)
    print(format_table(result))
    if args.out:
        atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
