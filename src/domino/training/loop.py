"""The model-based loop (Algorithm 1): collect with CEM-MPC, train encoder + model, evaluate; resumable."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch
import yaml

from domino import config as C
from domino.data import Episode, TrajectoryStore
from domino.envs import env_info, get_model_spec, get_reward_fn, get_termination_fn
from domino.envs.confounders import draw
from domino.envs.registry import env_class
from domino.training.rollout import RolloutStats, evaluation_settings, make_envs, rollout
from domino.utils import append_jsonl, atomic_torch_save, atomic_write_text, seed_everything


class RunDirError(RuntimeError):
    """A run directory that is missing, corrupt, or was made with another config."""


CONFIG, METRICS, CHECKPOINT, BUFFER, TB = "config.yaml", "metrics.jsonl", "checkpoint.pt", "buffer", "tb"


def _seed(*parts: int) -> int:
    """A 31-bit seed derived from (run seed, iteration, purpose, ...), stable across resumes."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0] & 0x7FFFFFFF)


# ----------------------------------------------------------------------------------------------
# building blocks shared by `train` and `evaluate`
# ----------------------------------------------------------------------------------------------
def make_trainer(cfg: C.RunConfig):
    """A fresh Trainer for ``cfg`` (weights initialised from ``cfg.seed``)."""
    from domino.methods import model_config
    from domino.training.trainer import Trainer

    probe = gym.make(env_info(cfg.env).id)
    obs_dim, act_dim = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    seed_everything(cfg.seed)
    return Trainer(model_config(cfg.method, **cfg.model), obs_dim, act_dim, get_model_spec(cfg.env),
                   seed=cfg.seed, device=cfg.device)


def make_agent(cfg: C.RunConfig, trainer, num_envs: int, seed: int, random: bool = False):
    """CEM-MPC agent on the trainer's world model, or the uniform random agent."""
    from domino.planning import MPCAgent, RandomAgent

    act_dim = trainer.world_model.act_dim
    if random:
        return RandomAgent(act_dim=act_dim, num_envs=num_envs, seed=seed)
    p = cfg.planner  # a CEMConfig with the agent's options added
    return MPCAgent(
        trainer.world_model, get_reward_fn(cfg.env), get_termination_fn(cfg.env), p,
        num_envs=num_envs, act_dim=act_dim, particles=p.particles, head_selection=p.head_selection,
        adapt_window=p.adapt_window, seed=seed, precision=p.precision, compile=p.compile,
    )


@dataclass
class EvalResult:
    mean_return: float
    by_setting: dict[str, float]
    episodes: list[Episode]
    steps: int
    plan_ms_per_step: float


def evaluate_agent(cfg: C.RunConfig, trainer, split: str, episodes_per_setting: int, seed: int,
                   settings: list[dict] | None = None, on_step: Callable[[int], None] | None = None,
                   envs_cache: dict | None = None) -> EvalResult:
    """Return per setting: every setting of ``split`` × ``episodes_per_setting``, all planned in one batch."""
    steps = C.episode_length(cfg.eval.episode_length, cfg.env)
    settings = settings if settings is not None else evaluation_settings(cfg.env, split, cfg.eval.settings)
    fixed = [s for s in settings for _ in range(episodes_per_setting)]
    key = (split, steps, tuple(tuple(sorted(f.items())) for f in fixed))  # envs are pinned to their settings
    envs = (envs_cache or {}).get(key) or make_envs(cfg.env, split, len(fixed), steps, fixed)
    if envs_cache is not None:
        envs_cache[key] = envs
    agent = make_agent(cfg, trainer, len(envs), seed)
    stats = RolloutStats()
    eps = rollout(envs, agent, steps, [_seed(seed, i) for i in range(len(envs))], stats, on_step)
    by: dict[str, list[float]] = {}
    for ep in eps:
        by.setdefault(ep.env_key, []).append(float(ep.rew.sum()))
    by_setting = {k: float(np.mean(v)) for k, v in by.items()}
    return EvalResult(float(np.mean([ep.rew.sum() for ep in eps])), by_setting, eps, stats.steps,
                      stats.plan_ms_per_step)


def _random_train_settings(cfg: C.RunConfig, count: int, seed: int) -> list[dict]:
    """``count`` confounder draws from the train split (the train-split evaluation episodes)."""
    sets = env_class(cfg.env).space.resolve("train")
    rng = np.random.default_rng(seed)
    return [draw(sets, rng) for _ in range(count)]


# ----------------------------------------------------------------------------------------------
# the run directory
# ----------------------------------------------------------------------------------------------
def read_metrics(run_dir: Path) -> list[dict]:
    """Whole lines of metrics.jsonl (a torn last line from a kill is dropped)."""
    path = Path(run_dir) / METRICS
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return records


def load_run_config(run_dir: Path) -> C.RunConfig:
    path = Path(run_dir) / CONFIG
    if not Path(run_dir).is_dir():
        raise RunDirError(f"run directory {str(run_dir)!r} does not exist")
    if not path.exists():
        raise RunDirError(f"{str(run_dir)!r} is not a run directory (no {CONFIG})")
    try:
        data = yaml.safe_load(path.read_text())
        if not isinstance(data, dict):
            raise ValueError("not a mapping")
        return C.from_dict(data)
    except (yaml.YAMLError, ValueError) as exc:
        raise RunDirError(f"corrupt {path}: {str(exc).splitlines()[0]}") from exc


def load_checkpoint(run_dir: Path) -> dict | None:
    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001  (any unpickling failure means a corrupt file)
        raise RunDirError(f"corrupt checkpoint {path}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from exc


def _config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    keys = sorted(set(a) | set(b))
    out = []
    for k in keys:
        va, vb = a.get(k, "<unset>"), b.get(k, "<unset>")
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} vs {vb!r}")
    return out


def _prepare_run_dir(cfg: C.RunConfig, run_dir: Path) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / CONFIG
    wanted = C.to_dict(cfg)
    if path.exists():
        saved = C.to_dict(load_run_config(run_dir))
        diff = _config_diff({**saved, "iterations": None}, {**wanted, "iterations": None})  # more iterations = extend
        if diff:
            raise RunDirError(
                f"run directory {str(run_dir)!r} was made with another config (saved vs requested: {'; '.join(diff[:3])})"
            )
        if saved == wanted:
            return
    atomic_write_text(path, yaml.safe_dump(wanted, sort_keys=False))


# ----------------------------------------------------------------------------------------------
# Algorithm 1
# ----------------------------------------------------------------------------------------------
def train(cfg: C.RunConfig, run_dir: str | Path, progress: bool = True, log: Callable[[str], None] = print) -> list[dict]:
    """Run (or resume) Algorithm 1 in ``run_dir``; returns every metrics record of the run."""
    run_dir = Path(run_dir)
    _prepare_run_dir(cfg, run_dir)
    torch.set_num_threads(cfg.torch_threads)
    trainer = make_trainer(cfg)
    store = TrajectoryStore()
    start, wall_before, env_steps = 0, 0.0, 0
    records = read_metrics(run_dir)
    ckpt = load_checkpoint(run_dir)
    buffer = run_dir / BUFFER
    if ckpt is not None:
        trainer.load_state_dict(ckpt["trainer"])
        start = ckpt["iteration"] + 1
        _drop_episodes(buffer, ckpt["num_episodes"])  # those of an iteration that did not complete
        store = TrajectoryStore.load(buffer) if buffer.exists() else TrajectoryStore()
        if len(store) != ckpt["num_episodes"]:
            raise RunDirError(f"{buffer} holds {len(store)} episodes, the checkpoint expects {ckpt['num_episodes']}")
        records = [r for r in records if r["iteration"] < start]
        if not records or records[-1]["iteration"] < ckpt["iteration"]:
            records.append(ckpt["record"])  # killed between checkpoint and metrics line
        wall_before, env_steps = ckpt["record"]["wall_s"], ckpt["record"]["env_steps"]
    else:  # killed during iteration 0 (or a fresh run): nothing of it counts
        records = []
        _drop_episodes(buffer, 0)
    atomic_write_text(run_dir / METRICS, "".join(json.dumps(r, sort_keys=True) + "\n" for r in records))
    if start >= cfg.iterations:
        log(f"{run_dir}: all {cfg.iterations} iterations already complete")
        return records
    if start > 0:
        log(f"{run_dir}: resuming after iteration {start - 1} ({len(store)} episodes in the buffer)")

    collect_len = C.episode_length(cfg.collect.episode_length, cfg.env)
    eval_len = C.episode_length(cfg.eval.episode_length, cfg.env)
    n_envs = min(cfg.collect.num_envs, cfg.collect.episodes)
    collect_envs = make_envs(cfg.env, "train", n_envs, collect_len)
    test_settings = evaluation_settings(cfg.env, "test", cfg.eval.settings)
    envs_cache: dict = {}
    writer = _tensorboard(run_dir / TB)
    bar = _Progress(enabled=progress, cfg=cfg, start=start)
    t_run = time.perf_counter()
    try:
        for it in range(start, cfg.iterations):
            seed_everything(_seed(cfg.seed, it, 0))
            t_it = time.perf_counter()
            # -- collect (Algorithm 1: sample u ~ p_train at every reset, act by CEM-MPC with the context)
            bar.phase(it, "collect", cfg.collect.episodes * collect_len)
            stats = RolloutStats()
            random_actions = it == 0 and cfg.collect.random_first_iteration
            new_eps: list[Episode] = []
            for first in range(0, cfg.collect.episodes, n_envs):
                count = min(n_envs, cfg.collect.episodes - first)
                agent = make_agent(cfg, trainer, count, _seed(cfg.seed, it, 1, first), random=random_actions)
                seeds = [_seed(cfg.seed, it, 2, first + i) for i in range(count)]
                new_eps += rollout(collect_envs[:count], agent, collect_len, seeds, stats,
                                   on_step=lambda n, c=count: bar.advance(n * c))
            for ep in new_eps:
                store.add(ep)
            store.save(buffer)
            collect_s = time.perf_counter() - t_it
            env_steps += stats.steps
            # -- train encoder + model
            t0 = time.perf_counter()
            epochs = trainer.config.epochs
            bar.phase(it, "train", epochs)
            losses = trainer.train(store, progress=lambda e, l: bar.advance(1, **_short(l)))
            train_s = time.perf_counter() - t0
            # -- evaluate on unseen confounders (test split) and on the train split
            t0 = time.perf_counter()
            n_train = cfg.eval.train_episodes
            bar.phase(it, "evaluate", (len(test_settings) * cfg.eval.episodes_per_setting + n_train) * eval_len)
            test = evaluate_agent(cfg, trainer, "test", cfg.eval.episodes_per_setting, _seed(cfg.seed, it, 3),
                                  test_settings, on_step=lambda n: bar.advance(n * len(test_settings) * cfg.eval.episodes_per_setting),
                                  envs_cache=envs_cache)
            train_eval = None
            if n_train:
                settings = _random_train_settings(cfg, n_train, _seed(cfg.seed, it, 4))
                train_eval = evaluate_agent(cfg, trainer, "train", 1, _seed(cfg.seed, it, 5), settings,
                                            on_step=lambda n: bar.advance(n * n_train))
            pred_error = trainer.one_step_error(_store_of(test.episodes))
            eval_s = time.perf_counter() - t0
            collect_return = float(np.mean([ep.rew.sum() for ep in new_eps]))
            record: dict[str, Any] = {
                "iteration": it,
                "env_steps": env_steps,
                "episodes": len(store),
                "wall_s": round(wall_before + time.perf_counter() - t_run, 3),
                "collect_return": collect_return,
                "train_return": train_eval.mean_return if train_eval else collect_return,
                "test_return": test.mean_return,
                "test_return_by_setting": test.by_setting,
                "pred_error_test": pred_error,
                "collect_s": round(collect_s, 3),
                "train_s": round(train_s, 3),
                "eval_s": round(eval_s, 3),
                "plan_ms_per_step": None if random_actions else round(stats.plan_ms_per_step, 3),
                "eval_plan_ms_per_step": round(test.plan_ms_per_step, 3),
                **{k: v for k, v in losses[-1].items()},
            }
            atomic_torch_save({"iteration": it, "trainer": trainer.state_dict(), "num_episodes": len(store),
                               "record": record, "config": C.to_dict(cfg)}, run_dir / CHECKPOINT)
            append_jsonl(run_dir / METRICS, record)
            records.append(record)
            _log_tensorboard(writer, record)
            bar.done(it, record)
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    return records


def _store_of(episodes: list[Episode]) -> TrajectoryStore:
    store = TrajectoryStore()
    for ep in episodes:
        store.add(ep)
    return store


def _drop_episodes(buffer: Path, keep: int) -> None:
    """Delete buffered episodes with index >= ``keep`` (written by an iteration that did not complete)."""
    for path in buffer.glob("episode_*.npz"):
        try:
            index = int(path.stem.split("_")[1])
        except (IndexError, ValueError):
            continue
        if index >= keep:
            path.unlink()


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
    for key, value in record["test_return_by_setting"].items():
        writer.add_scalar(f"test_return_by_setting/{key}", value, record["iteration"])
    writer.flush()


class _Progress:
    """A rich progress bar: iteration, phase, steps/s and ETA (a no-op when disabled)."""

    def __init__(self, enabled: bool, cfg: C.RunConfig, start: int) -> None:
        self.enabled = enabled
        self.cfg = cfg
        if not enabled:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(bar_width=24), MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
        )
        self.progress.start()
        self.overall = self.progress.add_task(f"{cfg.method} {env_info(cfg.env).alias}", total=cfg.iterations,
                                              completed=start, rate="", info="")
        self.task = None
        self.unit = ""

    def phase(self, it: int, name: str, total: int) -> None:
        if not self.enabled:
            return
        if self.task is not None:
            self.progress.remove_task(self.task)
        self.unit = "epochs" if name == "train" else "steps"
        self.t0, self.count = time.perf_counter(), 0
        self.task = self.progress.add_task(f"  iter {it + 1}/{self.cfg.iterations} {name}", total=total, rate="", info="")

    def advance(self, n: int, **info: float) -> None:
        if not self.enabled or self.task is None:
            return
        self.count += n
        rate = self.count / max(time.perf_counter() - self.t0, 1e-9)
        text = " ".join(f"{k}={v:.3g}" for k, v in info.items())
        self.progress.update(self.task, advance=n, rate=f"{rate:7.1f} {self.unit}/s", info=text)

    def done(self, it: int, record: dict) -> None:
        if not self.enabled:
            return
        self.progress.update(self.overall, completed=it + 1,
                             info=f"test {record['test_return']:.1f} train {record['train_return']:.1f}")
        self.progress.console.print(
            f"iteration {it}: test_return {record['test_return']:.2f}  train_return {record['train_return']:.2f}  "
            f"pred_error_test {record['pred_error_test']:.4g}  ({record['collect_s']:.0f}s collect, "
            f"{record['train_s']:.0f}s train, {record['eval_s']:.0f}s eval)"
        )

    def close(self) -> None:
        if self.enabled:
            self.progress.stop()


def evaluate_run(run_dir: str | Path, split: str = "test", episodes: int | None = None, seed: int = 12345,
                 progress: bool = False) -> dict[str, Any]:
    """Evaluate a run directory's last checkpoint on ``split`` (every setting); a JSON-able summary."""
    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    ckpt = load_checkpoint(run_dir)
    if ckpt is None:
        raise RunDirError(f"{str(run_dir)!r} has no checkpoint yet (no completed iteration)")
    if split not in ("test", "train"):
        raise RunDirError(f"unknown split {split!r}; valid splits: test, train")
    torch.set_num_threads(cfg.torch_threads)
    trainer = make_trainer(cfg)
    trainer.load_state_dict(ckpt["trainer"])
    n = episodes if episodes is not None else cfg.eval.episodes_per_setting
    if n < 1:
        raise RunDirError(f"--episodes must be >= 1, got {n}")
    result = evaluate_agent(cfg, trainer, split, n, seed)
    return {
        "run_dir": str(run_dir), "env": cfg.env, "method": cfg.method, "iteration": ckpt["iteration"],
        "split": split, "episodes_per_setting": n, "mean_return": result.mean_return,
        "return_by_setting": result.by_setting,
        "pred_error": trainer.one_step_error(_store_of(result.episodes)),
    }

