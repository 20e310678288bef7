"""Benchmark env stepping speed: prints a markdown table and writes the rows as JSON (``--out``)."""

from __future__ import annotations

import argparse
import json
import platform

from domino.bench.envs import format_table, run
from domino.utils import atomic_write_text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=2000, help="env steps per env (default 2000)")
    parser.add_argument("--repeats", type=int, default=3, help="alternating timing rounds, best kept (default 3)")
    parser.add_argument("--out", default=None, help="write the rows as JSON to this path")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error(f"--steps and --repeats must be positive integers, got {args.steps}, {args.repeats}")
    rows = run(steps=args.steps, repeats=args.repeats)
    print(format_table(rows))
    if args.out:
        import mujoco

        payload = {"benchmark": "envs", "machine": platform.processor() or platform.machine(),
                   "python": platform.python_version(), "mujoco": mujoco.__version__, "rows": rows}
        atomic_write_text(args.out, json.dumps(payload, indent=2) + "\n")


if __name__ == "__main__":
    main()
