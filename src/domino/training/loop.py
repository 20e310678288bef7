"""The model-based loop (Algorithm 1): collect with CEM-MPC, train encoder + model, evaluate; resumable."""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from domino import config as C
from domino import runs
from domino.data import Episode, TrajectoryStore
from domino.runs import BUFFER, CHECKPOINT, METRICS, TB, RunDirError, load_checkpoint, prepare_run_dir
from domino.runs import derive_seed as _seed
from domino.training.build import load_trainer_state, make_agent, make_trainer
from domino.training.evaluation import eval_steps, evaluate_protocol, plan_check
from domino.training.progress import LoopProgress
from domino.training.rollout import RolloutStats, evaluation_settings, make_envs, rollout
from domino.utils import append_jsonl, atomic_torch_save, seed_everything

# the metrics keys that are wall-clock measurements (they differ between otherwise identical runs)
TIMING_KEYS = frozenset({"wall_s", "collect_s", "train_s", "eval_s", "plan_ms_per_step", "plan_s",
                         "eval_plan_ms_per_step", "instrument_s"})


def train(cfg: C.RunConfig, run_dir: str | Path, progress: bool = True, log: Callable[[str], None] = print,
          restart: bool = False) -> list[dict]:
    """Run (or resume) Algorithm 1 in ``run_dir``; returns every metrics record of the run. The run directory's
    rules (exclusive lock, strict metrics, resume or refuse, config.yaml rewritten after the work): domino.runs.
    ``restart``: delete the run's buffer, metrics, checkpoint and TensorBoard events first and start over."""
    if C.is_baseline(cfg.method):
        raise C.ConfigError(f"{cfg.method!r} is a reference agent, not a method to train: use `domino baseline --agent {cfg.method}`")
    C.validate(cfg)
    C.check_device(cfg.device)
    with runs.writing(run_dir) as path:
        return _train(cfg, path, progress, log, restart)


@dataclass
class _Run:
    """What one ``train`` call carries from iteration to iteration."""

    cfg: C.RunConfig
    run_dir: Path
    trainer: Any
    store: TrajectoryStore
    records: list[dict]
    start: int = 0  # the first iteration to run
    wall_before: float = 0.0  # wall seconds of the iterations before a resume
    env_steps: int = 0


def _resume(cfg: C.RunConfig, run_dir: Path, log: Callable[[str], None], restart: bool) -> tuple[_Run, bool]:
    """The run to continue in the locked ``run_dir`` (fresh, resumed from its checkpoint, or restarted) and whether
    every iteration is already done; the rules are domino.runs'."""
    saved = prepare_run_dir(cfg, run_dir)  # the saved config (RunDirError: another one), None: a fresh run
    if restart:
        runs.restart_run_dir(run_dir)
        log(f"{run_dir}: --restart: deleted its buffer, metrics, checkpoint and TensorBoard events; starting over")
    torch.set_num_threads(cfg.torch_threads)
    run = _Run(cfg, run_dir, make_trainer(cfg), TrajectoryStore(), [])
    metrics = runs.scan_metrics(run_dir)  # RunDirError naming a malformed line
    ckpt = load_checkpoint(run_dir)
    if ckpt is not None:
        load_trainer_state(run.trainer, ckpt, run_dir / CHECKPOINT)  # RunDirError: another kind of run, or config
    done = runs.check_resume(metrics, None if ckpt is None else ckpt["iteration"], cfg.iterations)
    runs.check_iterations(run_dir, None if saved is None else saved.iterations, cfg.iterations,
                          done if ckpt is not None else 0)
    buffer = run_dir / BUFFER
    if ckpt is not None:
        run.start = done
        runs.drop_episodes(buffer, ckpt["num_episodes"])  # those of an iteration that did not complete
        run.store = TrajectoryStore.load(buffer) if buffer.exists() else TrajectoryStore()
        if len(run.store) != ckpt["num_episodes"]:
            raise RunDirError(f"{buffer} holds {len(run.store)} episodes, the checkpoint expects "
                              f"{ckpt['num_episodes']}; rerun with --restart to start over")
        run.records = runs.repair_metrics(metrics, ckpt)  # a torn last line dropped, the checkpoint's line appended
        run.wall_before, run.env_steps = ckpt["record"]["wall_s"], ckpt["record"]["env_steps"]
    elif done:  # every iteration's metrics and no checkpoint: a results tree (config.yaml + metrics.jsonl)
        run.records = metrics.records
        return run, True
    else:  # killed during iteration 0 (or a fresh run): nothing of it counts
        runs.drop_episodes(buffer, 0)
        run.records = runs.repair_metrics(metrics, None)
    if saved is None:
        runs.write_config(run_dir, C.to_dict(cfg))  # a fresh run: its config before its first iteration
    elif C.to_dict(saved) != C.to_dict(cfg) and run.start < cfg.iterations:  # an extend: once an iteration is done
        run.records = runs.ExtendOnFirstRecord(run.records, lambda: runs.write_config(run_dir, C.to_dict(cfg)))
    return run, run.start >= cfg.iterations


def _train(cfg: C.RunConfig, run_dir: Path, progress: bool, log: Callable[[str], None], restart: bool) -> list[dict]:
    """``train`` with the run directory locked: resume, then the iterations left."""
    run, complete = _resume(cfg, run_dir, log, restart)
    if complete:
        log(f"{run_dir}: all {cfg.iterations} iterations already complete")
        return run.records
    if run.start > 0:
        log(f"{run_dir}: resuming after iteration {run.start - 1} ({len(run.store)} episodes in the buffer)")
    collect_len = C.episode_length(cfg.collect.episode_length, cfg.env)
    collect_envs = make_envs(cfg.env, "train", min(cfg.collect.num_envs, cfg.collect.episodes), collect_len)
    test_settings = evaluation_settings(cfg.env, "test", cfg.eval.settings)
    envs_cache: dict = {}
    writer = _tensorboard(run_dir / TB)
    bar = LoopProgress(enabled=progress, cfg=cfg, start=run.start, log=log)
    t_run = time.perf_counter()
    try:
        for it in range(run.start, cfg.iterations):
            seed_everything(_seed(cfg.seed, it, 0))
            t_it = time.perf_counter()
            new_eps, stats = _collect(run, it, collect_envs, collect_len, len(test_settings), bar)
            collect_s = time.perf_counter() - t_it
            t0 = time.perf_counter()  # instruments of the model that planned this data, before it trains on it
            random_actions = _acts_randomly(cfg, it)
            diagnostics = {} if random_actions else _fresh_data_instruments(cfg, run.trainer, new_eps, it, collect_len)
            instrument_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            losses = _update_model(run, bar, it, diagnostics)
            train_s = time.perf_counter() - t0
            collect_return = float(np.mean([ep.rew.sum() for ep in new_eps]))
            t0 = time.perf_counter()  # evaluate on unseen confounders (test split) and on the train split
            evaluated = None
            if cfg.eval.evaluates(it, cfg.iterations):
                bar.phase(it, "evaluate", eval_steps(cfg, len(test_settings)))
                evaluated = evaluate_protocol(cfg, run.trainer, it, test_settings, envs_cache, bar.advance)
            eval_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            if evaluated is not None:  # the plans of the test episodes: imagined vs real
                test_check = plan_check(cfg, run.trainer, evaluated.test.episodes, _seed(cfg.seed, it, 7),
                                         C.episode_length(cfg.eval.episode_length, cfg.env))
                diagnostics.update({f"test_{k}": v for k, v in test_check.items()})
            diagnostics["instrument_s"] = round(instrument_s + time.perf_counter() - t0, 3)
            record: dict[str, Any] = {
                "iteration": it,
                "env_steps": run.env_steps,
                "episodes": len(run.store),
                "wall_s": round(run.wall_before + time.perf_counter() - t_run, 3),
                "collect_return": collect_return,
                **({} if evaluated is None else evaluated.record(default_train_return=collect_return)),
                "collect_s": round(collect_s, 3),
                "train_s": round(train_s, 3),
                "eval_s": round(eval_s, 3),
                "plan_ms_per_step": None if random_actions else round(stats.plan_ms_per_step, 3),
                "plan_s": round(stats.act_seconds, 3),  # time inside the agent while collecting
                **{k: v for k, v in losses[-1].items()},
                **diagnostics,
            }
            _finish_iteration(run, it, record, writer)
            bar.done(it, record)
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    return run.records


def _acts_randomly(cfg: C.RunConfig, it: int) -> bool:
    """Whether iteration ``it`` collects with uniform random actions (iteration 0 unless disabled)."""
    return it == 0 and cfg.collect.random_first_iteration


_ESTIMATE_AFTER = 5  # control steps of the first planning iteration timed before the per-iteration estimate


def _collect(run: _Run, it: int, envs: list, length: int, num_test_settings: int,
             bar: LoopProgress) -> tuple[list[Episode], RolloutStats]:
    """Algorithm 1's collection: ``collect.episodes`` train-split episodes (u ~ p_train at every reset) acted by
    CEM-MPC with the context (uniform random actions in iteration 0), batched over the envs; saved to the buffer."""
    cfg, store = run.cfg, run.store
    bar.phase(it, "collect", cfg.collect.episodes * length)
    stats = RolloutStats()
    random_actions = _acts_randomly(cfg, it)
    new_eps: list[Episode] = []
    n_envs = len(envs)
    for first in range(0, cfg.collect.episodes, n_envs):
        count = min(n_envs, cfg.collect.episodes - first)
        agent = make_agent(cfg, run.trainer, count, _seed(cfg.seed, it, 1, first), random=random_actions)
        seeds = [_seed(cfg.seed, it, 2, first + i) for i in range(count)]

        def on_step(n: int, c: int = count) -> None:
            bar.advance(n * c)
            if not random_actions and stats.act_calls == _ESTIMATE_AFTER:
                evaluation = eval_steps(cfg, num_test_settings) if cfg.eval.evaluates(it, cfg.iterations) else 0
                bar.estimate(stats.act_seconds / stats.act_calls / c, cfg.collect.episodes * length + evaluation)

        new_eps += rollout(envs[:count], agent, length, seeds, stats, on_step=on_step)
    for ep in new_eps:
        store.add(ep)
    buffer = run.run_dir / BUFFER
    _crash_point("buffer-partial", it, lambda: TrajectoryStore(store.episodes[: len(store) - len(new_eps) + 1]).save(buffer))
    store.save(buffer)
    _crash_point("buffer", it)
    run.env_steps += stats.steps
    return new_eps, stats


def _update_model(run: _Run, bar: LoopProgress, it: int, diagnostics: dict[str, Any]) -> list[dict[str, float]]:
    """Train encoder + model on the whole store; the training instruments go into ``diagnostics``."""
    trainer = run.trainer
    bar.phase(it, "train", trainer.config.epochs)
    steps_before = trainer.steps_done
    losses = trainer.train(run.store, progress=lambda e, l: bar.advance(1, **_short(l)))
    diagnostics.update(_training_instruments(losses, trainer.steps_done - steps_before))
    return losses


def _finish_iteration(run: _Run, it: int, record: dict[str, Any], writer) -> None:
    """Checkpoint, then the metrics line (the order the resume rules rely on), then TensorBoard."""
    atomic_torch_save({"iteration": it, "trainer": run.trainer.state_dict(), "num_episodes": len(run.store),
                       "record": record, "config": C.to_dict(run.cfg)}, run.run_dir / CHECKPOINT)
    _crash_point("checkpoint", it)
    append_jsonl(run.run_dir / METRICS, record)
    _crash_point("metrics", it)
    run.records.append(record)
    _log_tensorboard(writer, record)


CRASH_AT = "DOMINO_CRASH_AT"  # test hook, "<boundary>:<iteration>": SIGKILL this process at that point of train()
CRASH_BOUNDARIES = ("buffer-partial", "buffer", "checkpoint", "metrics")


def _crash_point(boundary: str, it: int, before: Callable[[], None] | None = None) -> None:
    """Test hook of the resume tests: if ``$DOMINO_CRASH_AT`` is ``<boundary>:<it>``, run ``before`` and SIGKILL.

    ``buffer-partial``: only the first of the iteration's new episodes saved; ``buffer``: all saved, no checkpoint
    yet; ``checkpoint``: checkpoint written, no metrics line yet; ``metrics``: the iteration's metrics line appended.
    """
    if os.environ.get(CRASH_AT) == f"{boundary}:{it}":
        if before is not None:
            before()
        os.kill(os.getpid(), signal.SIGKILL)


def _fresh_data_instruments(cfg: C.RunConfig, trainer, episodes: list[Episode], it: int,
                            time_limit: int) -> dict[str, Any]:
    """The model that planned ``episodes`` (not trained on them yet) scored on them: imagined vs real return and
    k-step errors of its plans (``plan_*``, ``kstep_*``), one-step NLL and MSE (``fresh_nll``, ``fresh_one_step_mse``)."""
    fresh = TrajectoryStore(episodes)
    return {**plan_check(cfg, trainer, episodes, _seed(cfg.seed, it, 6), time_limit),
            "fresh_nll": trainer.heldout_nll(fresh), "fresh_one_step_mse": trainer.one_step_error(fresh)}


def _training_instruments(losses: list[dict[str, float]], grad_steps: int) -> dict[str, Any]:
    """Is the model converged when it plans: gradient steps and epochs of this iteration, loss_pred per epoch
    (and the held-out NLL per epoch under early stopping)."""
    out: dict[str, Any] = {"grad_steps": grad_steps, "epochs_run": len(losses),
                           "loss_pred_by_epoch": [round(float(l["loss_pred"]), 5) for l in losses]}
    if losses and "holdout_nll" in losses[0]:
        out["holdout_nll_by_epoch"] = [round(float(l["holdout_nll"]), 5) for l in losses]
    return out


def _short(losses: dict) -> dict:
    return {k: v for k, v in losses.items() if k in ("loss_pred", "loss_nce")}


def _tensorboard(path: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is a dependency, but keep the loop alive without it
        return None
    return SummaryWriter(str(path))


def _log_tensorboard(writer, record: dict) -> None:
    if writer is None:
        return
    for key, value in record.items():
        if isinstance(value, (int, float)) and key != "iteration" and value is not None:
            writer.add_scalar(key, value, record["iteration"])
    for key, value in record.get("test_return_by_setting", {}).items():
        writer.add_scalar(f"test_return_by_setting/{key}", value, record["iteration"])
    writer.flush()
