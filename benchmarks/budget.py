"""The planning budget curve (see domino.bench.budget): oracle return vs model evaluations per env step, CEM vs
iCEM, on Pendulum-m-l, CartPoleSwingUp-f-l and HalfCheetah-m-d (--envs: a subset); --run adds trained models' rows.

Writes budget.json, budget.md and budget.png into --out and prints the table.
"""

from __future__ import annotations

import argparse

from domino.bench.budget import format_table, run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true", help="shorter episodes, 3 planners (a smoke check, ~1 min)")
    p.add_argument("--run", nargs="+", default=None,
                   help="run directories (e.g. the seeds of one method): also plan with their trained models at each "
                        "budget; several give their mean ± std")
    p.add_argument("--envs", nargs="+", default=None,
                   help="only these envs (ids or aliases, e.g. pendulum-m-l; default: the three of the curve)")
    p.add_argument("--random-episodes", type=int, default=3, help="random-agent episodes per setting (the floor)")
    p.add_argument("--threads", type=int, default=2, help="torch threads and MuJoCo rollout threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/bench/budget", help="where budget.{json,md,png} go")
    a = p.parse_args()
    envs = None
    if a.envs:
        from domino.bench.budget import env_budget
        from domino.envs import env_info
        from domino.envs.registry import UnknownEnvError

        try:
            ids = [env_info(e).id for e in a.envs]
        except UnknownEnvError as exc:  # one line naming the valid ids, exit 2
            p.error(exc.args[0])
        envs = {i: env_budget(i, a.quick) for i in ids}
    result = run(quick=a.quick, envs=envs, run_dir=a.run, random_episodes=a.random_episodes, threads=a.threads,
                 seed=a.seed, out=a.out)
    print(format_table(result))
    print(f"wrote {result['out']}/budget.json, budget.md, budget.png")


if __name__ == "__main__":
    main()
