"""A CI-sized check that the loop still learns on MuJoCo: it fails when the plain ensemble stops learning
HalfCheetah-m-d's dynamics well enough to plan with.

Preset `mujoco` cut to 2 iterations of 10 × 100-step episodes (1,000 uniform random steps, a model trained on
them, then 1,000 planned steps and a model trained on all 2,000) with one-step prediction windows
(`model.future: 1`), 25 epochs and iCEM 32 × 10 × 3; the train-split evaluation is 4 train-split settings ×
100 steps after the second iteration, beside the uniform random agent on the same settings and reset seeds
(`domino baseline --agent random`, same config).

Measured on this 2-core CPU (`python tests/test_mujoco_learning.py 0,1 [--untrained]`; train-split return over
the 4 × 100 steps): learned − random = +24.0 (seed 0: 1.1 vs −22.8), +23.3 (seed 1: −3.7 vs −27.0); the same
run with an untrained model (`model.lr=1e-12`, same planner) −5.1 at seed 0. The margin of 10 separates the
two by 13 and 15. About 76 s of CPU time per run (409 s wall with four other jobs on the two cores).
"""

from __future__ import annotations

import sys
import time

from domino import config as C
from domino.experiments.baseline import run_baseline
from domino.training.loop import train

OVERRIDES = ["iterations=2", "collect.episode_length=100", "eval.episode_length=100", "eval.train_episodes=4",
             "model.future=1", "model.epochs=25", "planner.population=32", "planner.horizon=10"]
MARGIN = 10.0  # train-split return over random, per 4 × 100 steps (measured: learned +23 … +24, untrained −5)


def learning_margin(seed: int, root, extra: tuple[str, ...] = ()) -> tuple[float, float]:
    """(train-split return after 2 iterations, the random agent's on the same settings) at ``seed``."""
    cfg = C.build_config("halfcheetah-m-d", "vanilla", "mujoco", seed, C.parse_overrides([*OVERRIDES, *extra]))
    learned = train(cfg, root / f"vanilla-s{seed}", progress=False, log=lambda m: None)[-1]["train_return"]
    rnd = C.build_config("halfcheetah-m-d", "random", "mujoco", seed, C.parse_overrides(OVERRIDES))
    random_return = run_baseline(rnd, root / f"random-s{seed}", log=lambda m: None)[0]["train_return"]
    return float(learned), float(random_return)


def test_halfcheetah_plain_ensemble_beats_random_after_two_iterations(tmp_path):
    learned, random_return = learning_margin(0, tmp_path)
    assert learned - random_return > MARGIN, (learned, random_return)


if __name__ == "__main__":  # the measurement behind MARGIN: python tests/test_mujoco_learning.py 0,1,2 [--untrained]
    import tempfile
    from pathlib import Path

    extra = ("model.lr=1e-12",) if "--untrained" in sys.argv else ()
    for s in [int(x) for x in sys.argv[1].split(",")]:
        t0 = time.perf_counter()
        a, b = learning_margin(s, Path(tempfile.mkdtemp()), extra)
        print(f"seed {s}: train-split return {a:.1f}, random {b:.1f}, margin {a - b:+.1f} ({time.perf_counter() - t0:.0f} s)")
