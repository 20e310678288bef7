"""A PPO run: its config built from a preset, ``--set`` overrides and an encoder run; training it in a run
directory (resume, extend, refuse), one iteration = ``updates_per_iteration`` updates and an evaluation."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from domino import config as C
from domino import runs
from domino.runs import CHECKPOINT, METRICS, RunDirError
from domino.runs import derive_seed as _seed
from domino.envs import env_info
from domino.presets import PPO_PRESET_DIR
from domino.training.ppo.config import (PPOConfig, apply_override, load_ppo_preset, ppo_to_dict,
                                        resolve_total_steps, steps_of, validate_ppo)
from domino.training.ppo.encoder import FrozenEncoder, load_encoder, rebuild_encoder
from domino.training.ppo.evaluation import Evaluator
from domino.training.ppo.learner import PPOLearner
from domino.training.ppo.progress import PPOProgress
from domino.training.ppo.rundir import load_ppo_checkpoint, saved_config
from domino.training.ppo.runner import VecRunner
from domino.training.rollout import make_envs
from domino.utils import append_jsonl, atomic_torch_save, seed_everything

TIMING_KEYS = ("wall_s", "collect_s", "train_s", "eval_s", "steps_per_s")
_LAST_OF_ITERATION = ("kl_coef", "lr", "clip_range", "log_std_mean")  # logged as their last update's value


def build_ppo_config(env: str, preset: str = "paper", seed: int = 0, overrides: Mapping[str, Any] | None = None,
                     encoder: str | Path | None = None, steps: int | None = None) -> PPOConfig:
    """Defaults <- PPO preset <- ``--set`` overrides (<- ``--steps``), env-dependent values resolved, validated.

    ``encoder``: a model-based run directory (checked here: it must exist, have a context and match the env).
    """
    C.check_seed(seed)
    info = env_info(env)
    preset = C.canonical_preset(preset, PPO_PRESET_DIR, "PPO preset")
    cfg = PPOConfig(env=info.id, preset=preset, seed=seed)
    for key, value in {**load_ppo_preset(preset), **(overrides or {})}.items():
        apply_override(cfg, key, value)
    if steps is not None:
        apply_override(cfg, "total_steps", int(steps))
    cfg.total_steps = resolve_total_steps(cfg.total_steps, cfg.env)
    if encoder is not None:
        loaded = load_encoder(encoder, cfg.env, cfg.device)
        cfg.encoder = str(Path(encoder).resolve())
        cfg.encoder_method, cfg.encoder_iteration = loaded.method, loaded.iteration
        cfg.encoder_config = loaded.config
        cfg.method = f"ppo+{loaded.method}"
    validate_ppo(cfg)
    C.check_device(cfg.device)
    return cfg


def train_ppo(cfg: PPOConfig, run_dir: str | Path, progress: bool = True, log: Callable[[str], None] = print,
              stop_after: int | None = None, restart: bool = False) -> list[dict]:
    """Run (or resume) PPO in ``run_dir``; every metrics record of the run. ``stop_after``: return after that
    many iterations of this call (a test hook standing in for a kill at an iteration boundary). The run
    directory's rules (lock, strict metrics, resume or refuse): domino.runs; ``restart``: start over."""
    validate_ppo(cfg)
    C.check_device(cfg.device)
    with runs.writing(run_dir) as path:
        return _train_ppo(cfg, path, progress, log, stop_after, restart)


def _open_run_dir(cfg: PPOConfig, run_dir: Path, log: Callable[[str], None],
                  restart: bool) -> tuple[PPOConfig | None, runs.MetricsFile, dict | None, int]:
    """(saved config, metrics, checkpoint, completed iterations) of ``run_dir``; RunDirError where ``cfg`` may
    not resume it. ``restart`` deletes its metrics and checkpoint first."""
    saved = saved_config(cfg, run_dir)
    if restart:
        runs.restart_run_dir(run_dir)
        log(f"{run_dir}: --restart: deleted its metrics and checkpoint; starting over")
    metrics = runs.scan_metrics(run_dir)
    ckpt = load_ppo_checkpoint(run_dir)
    done = runs.check_resume(metrics, None if ckpt is None else ckpt["iteration"], cfg.iterations)
    if saved is not None and cfg.total_steps < saved.total_steps:
        raise RunDirError(f"total_steps={cfg.total_steps} is fewer than run directory {str(run_dir)!r} already has "
                          f"({saved.total_steps}); a run is never shortened: give --steps >= {saved.total_steps}, or another --out")
    runs.check_iterations(run_dir, None, cfg.iterations, done if ckpt is not None else 0, key="iterations (total_steps)")
    return saved, metrics, ckpt, done


def _make_learner(cfg: PPOConfig, encoder: FrozenEncoder | None) -> tuple[PPOLearner, list]:
    envs = make_envs(cfg.env, "train", cfg.num_envs, steps_of(cfg.episode_length, cfg.env))
    space = envs[0].action_space
    seed_everything(_seed(cfg.seed, 0x990))  # network init
    learner = PPOLearner(cfg, envs[0].observation_space.shape[0], space.shape[0], encoder, space.low, space.high)
    return learner, envs


def _restore(learner: PPOLearner, ckpt: dict, run_dir: Path) -> None:
    try:
        learner.load_state_dict(ckpt["learner"])
    except Exception as exc:  # noqa: BLE001  (shapes, keys: a checkpoint of another run)
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise RunDirError(f"checkpoint {run_dir / CHECKPOINT} does not fit this run's config ({detail[:200]}); "
                          f"rerun with --restart to start over") from exc


def _train_ppo(cfg: PPOConfig, run_dir: Path, progress: bool, log: Callable[[str], None], stop_after: int | None,
               restart: bool) -> list[dict]:
    torch.set_num_threads(cfg.torch_threads)
    saved, metrics, ckpt, done = _open_run_dir(cfg, run_dir, log, restart)
    complete = f"{run_dir}: all {cfg.iterations} iterations ({cfg.total_updates} updates) already complete"
    if ckpt is None and done:  # every iteration's metrics and no checkpoint: a results tree
        log(complete)
        return metrics.records
    encoder = rebuild_encoder(cfg, None if ckpt is None else ckpt.get("encoder"))
    learner, envs = _make_learner(cfg, encoder)
    start, wall_before, env_steps = 0, 0.0, 0
    if ckpt is not None:
        _restore(learner, ckpt, run_dir)
        start, wall_before, env_steps = done, ckpt["record"]["wall_s"], ckpt["record"]["env_steps"]
    records = runs.repair_metrics(metrics, ckpt)
    if saved is None:
        runs.write_config(run_dir, ppo_to_dict(cfg))  # a fresh run: its config before its first iteration
    if start >= cfg.iterations:
        for env in envs:
            env.close()
        log(complete)
        return records
    if start > 0:
        log(f"{run_dir}: resuming after iteration {start - 1} ({env_steps} env steps)")
    extend = saved is not None and ppo_to_dict(saved) != ppo_to_dict(cfg)  # config.yaml says so once an iteration is done
    runner = VecRunner(envs, encoder, learner.device)
    evaluator = Evaluator(cfg)
    bar = PPOProgress(progress, cfg, env_steps, log)
    t_run = time.perf_counter()
    try:
        for done_here, it in enumerate(range(start, cfg.iterations), 1):
            record = _iteration(cfg, it, learner, runner, evaluator, bar, env_steps)
            env_steps = record["env_steps"]
            record["wall_s"] = round(wall_before + time.perf_counter() - t_run, 3)
            atomic_torch_save({"kind": "ppo", "iteration": it, "learner": learner.state_dict(), "record": record,
                               "encoder": None if encoder is None else encoder.world_model.state_dict(),
                               "config": ppo_to_dict(cfg)}, run_dir / CHECKPOINT)
            append_jsonl(run_dir / METRICS, record)
            records.append(record)
            if extend:
                runs.write_config(run_dir, ppo_to_dict(cfg))
                extend = False
            bar.done(it, record)
            if stop_after is not None and done_here >= stop_after:
                break
    finally:
        bar.close()
        for env in envs:
            env.close()
        evaluator.close()
    return records


def _iteration(cfg: PPOConfig, it: int, learner: PPOLearner, runner: VecRunner, evaluator: Evaluator,
               bar: PPOProgress, env_steps: int) -> dict[str, Any]:
    """Iteration ``it``: fresh envs and RNGs seeded from (seed, it), its updates, an evaluation; its metrics record
    (``wall_s`` is the caller's)."""
    seed_everything(_seed(cfg.seed, it, 0))
    act_gen = torch.Generator(device=learner.device).manual_seed(_seed(cfg.seed, it, 1))
    perm_gen = torch.Generator().manual_seed(_seed(cfg.seed, it, 6))
    runner.reset([_seed(cfg.seed, it, 2, i) for i in range(cfg.num_envs)])
    n_updates = min(cfg.updates_per_iteration, cfg.total_updates - learner.updates_done)
    collect_s = train_s = 0.0
    finished: list[float] = []
    stats: list[dict] = []
    for _ in range(n_updates):
        t0 = time.perf_counter()
        batch, eps = learner.collect(runner, cfg.rollout_steps, act_gen)
        t1 = time.perf_counter()
        stats.append(learner.update(batch, perm_gen))
        collect_s += t1 - t0
        train_s += time.perf_counter() - t1
        finished += eps
        env_steps += cfg.batch_size
        bar.advance(cfg.batch_size)
    t0 = time.perf_counter()
    evaluated = evaluator.run(learner, it)
    eval_s = time.perf_counter() - t0
    return {
        "iteration": it,
        "updates": learner.updates_done,
        "env_steps": env_steps,
        "wall_s": None,
        "collect_return": float(np.mean(finished)) if finished else None,
        "collect_episodes": len(finished),
        **evaluated,
        "pred_error_test": None,  # no world model (report compatibility)
        **{k: float(np.mean([s[k] for s in stats])) for k in stats[0] if k not in _LAST_OF_ITERATION},
        **{k: stats[-1][k] for k in _LAST_OF_ITERATION},
        "collect_s": round(collect_s, 3),
        "train_s": round(train_s, 3),
        "eval_s": round(eval_s, 3),
        "steps_per_s": round(n_updates * cfg.batch_size / max(collect_s + train_s, 1e-9), 1),
    }
