"""`domino baseline`: the oracle (CEM on the true dynamics) and random reference rows, as run directories.

A baseline run directory has the layout of a learned run (``config.yaml`` with ``method: oracle`` or
``method: random`` and no model values, ``metrics.jsonl``) with exactly one metrics line (iteration 0)
holding the same keys as a learned run's, evaluated with the same protocol (test settings, reset
seeds of iteration 0, the run seed's train-split settings) and, for the oracle, the run's planner
budget. ``env_steps`` is 0 (nothing is collected) and ``pred_error_test`` is null (no model).

A killed baseline resumes after its test split: that split's result is kept in ``baseline-test.json`` (written
atomically, removed once the metrics line is written), so a rerun evaluates the train split only. The record is
the same as an uninterrupted run's bar the timings (each split's reset seeds are fixed by the run seed).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import torch

from domino import config as C
from domino import runs
from domino.planning.oracle import NoTrueDynamicsError, has_true_dynamics
from domino.runs import METRICS, RunDirError, prepare_run_dir, read_metrics
from domino.training.evaluation import EvalResult, Evaluated, eval_steps, evaluate_test_split, evaluate_train_split
from domino.training.rollout import evaluation_settings
from domino.utils import atomic_write_text

TEST_PART = "baseline-test.json"  # the test split's result while the train split runs


def run_baseline(cfg: C.RunConfig, run_dir: str | Path, progress: bool = False,
                 log: Callable[[str], None] = print) -> list[dict]:
    """Evaluate the ``oracle`` or ``random`` agent of ``cfg`` once into ``run_dir``; returns its metrics records.

    Re-running on a complete directory returns the saved record; a directory made with another config
    is refused (``RunDirError``), as for ``domino train``. The metrics line is written atomically.
    """
    if not C.is_baseline(cfg.method):
        raise C.ConfigError(f"unknown agent {cfg.method!r}; valid agents: {', '.join(C.BASELINE_AGENTS)}")
    if cfg.method == "oracle":
        if not has_true_dynamics(cfg.env):
            raise NoTrueDynamicsError(f"{cfg.env} has no true-dynamics model for the oracle agent")
    C.validate(cfg)
    C.check_device(cfg.device)
    with runs.writing(run_dir) as path:
        return _run_baseline(cfg, path, progress, log)


def _run_baseline(cfg: C.RunConfig, run_dir: Path, progress: bool, log: Callable[[str], None]) -> list[dict]:
    saved = prepare_run_dir(cfg, run_dir)  # RunDirError: another config
    records = read_metrics(run_dir)  # strict: RunDirError naming a malformed line
    if records:
        log(f"{run_dir}: the {cfg.method} baseline is already complete")
        return records[:1]
    if saved is None:
        runs.write_config(run_dir, C.to_dict(cfg))
    torch.set_num_threads(cfg.torch_threads)
    test_settings = evaluation_settings(cfg.env, "test", cfg.eval.settings)
    total = eval_steps(cfg, len(test_settings))
    log(f"{run_dir}: {cfg.method} on {cfg.env}, {len(test_settings)} test settings x "
        f"{cfg.eval.episodes_per_setting} episode(s) + {cfg.eval.train_episodes} train-split episode(s)")
    done = [0]
    t_last = [time.perf_counter()]

    def on_step(n: int) -> None:
        done[0] += n
        if progress and time.perf_counter() - t_last[0] > 10.0:
            t_last[0] = time.perf_counter()
            log(f"  {cfg.method}: {done[0]}/{total} env steps")

    test, test_s = _load_test_part(run_dir)
    if test is None:
        t0 = time.perf_counter()
        test = evaluate_test_split(cfg, None, 0, test_settings, on_step=on_step)
        test_s = time.perf_counter() - t0
        atomic_write_text(run_dir / TEST_PART, json.dumps(_test_part(test, test_s), sort_keys=True) + "\n")
    else:
        log(f"{run_dir}: the test split is done ({TEST_PART}); evaluating the train split")
        done[0] += test.steps  # env steps over all test episodes
    t0 = time.perf_counter()
    train = evaluate_train_split(cfg, None, 0, on_step=on_step)
    eval_s = test_s + time.perf_counter() - t0
    evaluated = Evaluated(test, train, None)
    record = {
        "iteration": 0,
        "env_steps": 0,
        "episodes": 0,
        "wall_s": round(eval_s, 3),
        "collect_return": None,
        **evaluated.record(),
        "collect_s": 0.0,
        "train_s": 0.0,
        "eval_s": round(eval_s, 3),
        "plan_ms_per_step": None,
        "plan_s": 0.0,
    }
    atomic_write_text(run_dir / METRICS, json.dumps(record, sort_keys=True) + "\n")  # one line, all or nothing
    (run_dir / TEST_PART).unlink(missing_ok=True)
    log(f"{run_dir}: {cfg.method} test_return {record['test_return']:.2f}, train_return {record['train_return']:.2f} "
        f"({eval_s:.0f} s, planning {record['eval_plan_ms_per_step']:.1f} ms per control step of the batch)")
    return [record]


def _test_part(test: EvalResult, seconds: float) -> dict:
    """What the record needs of the test split (the episodes are not kept: a baseline has no model to score)."""
    return {"mean_return": test.mean_return, "by_setting": test.by_setting, "steps": test.steps,
            "plan_ms_per_step": test.plan_ms_per_step, "seconds": seconds}


def _load_test_part(run_dir: Path) -> tuple[EvalResult | None, float]:
    """The test split of an interrupted run, and its seconds; (None, 0.0) when there is none."""
    path = run_dir / TEST_PART
    if not path.exists():
        return None, 0.0
    try:
        d = json.loads(path.read_text())
        return EvalResult(float(d["mean_return"]), {str(k): float(v) for k, v in d["by_setting"].items()}, [],
                          int(d["steps"]), float(d["plan_ms_per_step"])), float(d["seconds"])
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise RunDirError(f"{str(path)!r} is not a baseline's test split ({exc}); delete it to evaluate that split "
                          f"again") from exc
