"""CEM-MPC planning speed vs the matmul floor (see domino.bench.planning); prints a table, --out writes JSON."""

from __future__ import annotations

import argparse
import json

from domino.bench.planning import format_table, run
from domino.utils import atomic_write_text


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true", help="1 CEM iteration instead of 5")
    p.add_argument("--num-envs", type=int, nargs="+", default=[1, 10])
    p.add_argument("--precisions", nargs="+", default=["fp32", "medium", "bf16"], choices=["fp32", "high", "medium", "bf16"])
    p.add_argument("--no-compile", action="store_true", help="eager only")
    p.add_argument("--particles", type=int, default=20)
    p.add_argument("--iterations", type=int, default=None, help="CEM iterations (default 5; 1 with --quick)")
    p.add_argument("--repeats", type=int, default=2, help="timed planning steps per row (best is kept)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the result as JSON here")
    a = p.parse_args()
    result = run(quick=a.quick, num_envs=a.num_envs, precisions=a.precisions,
                 compile_modes=(False,) if a.no_compile else (False, True), particles=a.particles,
                 iterations=a.iterations, repeats=a.repeats, threads=a.threads, seed=a.seed)
    print(format_table(result))
    if a.out:
        atomic_write_text(a.out, json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
