"""The model-based loop (Algorithm 1): collect with CEM-MPC, train encoder + model, evaluate; resumable."""

from __future__ import annotations

import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from domino import config as C
from domino.data import Episode, TrajectoryStore
from domino.envs import env_info
from domino.envs.confounders import draw
from domino.envs.registry import env_class
from domino.training import instruments, ppo
from domino.training.build import make_agent, make_trainer
from domino.training.rollout import RolloutStats, evaluation_settings, make_envs, rollout, setting_key
from domino.utils import append_jsonl, atomic_torch_save, seed_everything


from domino import runs
from domino.runs import (  # noqa: F401  (the run-directory contract; re-exported for older importers)
    BUFFER,
    CHECKPOINT,
    CONFIG,
    METRICS,
    TB,
    RunDirError,
    load_checkpoint,
    load_run_config,
    prepare_run_dir,
    read_metrics,
)
from domino.runs import derive_seed as _seed


# ----------------------------------------------------------------------------------------------
# building blocks shared by `train` and `evaluate`
# ----------------------------------------------------------------------------------------------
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
    agent = make_agent(cfg, trainer, len(envs), seed, envs=envs)
    stats = RolloutStats()
    eps = rollout(envs, agent, steps, [_seed(seed, i) for i in range(len(envs))], stats, on_step)
    by: dict[str, list[float]] = {}
    for setting, ep in zip(fixed, eps):  # pinned settings: the episode's env_key; groups: e.g. mass=low,length=high
        pinned = not any(isinstance(v, (tuple, list)) for v in setting.values())
        by.setdefault(ep.env_key if pinned else setting_key(cfg.env, setting, split), []).append(float(ep.rew.sum()))
    by_setting = {k: float(np.mean(v)) for k, v in by.items()}
    return EvalResult(float(np.mean([ep.rew.sum() for ep in eps])), by_setting, eps, stats.steps,
                      stats.plan_ms_per_step)


@dataclass
class Evaluated:
    """One evaluation of the protocol: test split (every setting), train split (fixed random draws)."""

    test: EvalResult
    train: EvalResult | None
    pred_error_test: float | None

    def record(self, default_train_return: float | None = None) -> dict[str, Any]:
        """The metrics keys of one iteration's evaluation."""
        return {
            "train_return": self.train.mean_return if self.train else default_train_return,
            "train_return_by_setting": self.train.by_setting if self.train else {},
            "test_return": self.test.mean_return,
            "test_return_by_setting": self.test.by_setting,
            "pred_error_test": self.pred_error_test,
            "eval_plan_ms_per_step": round(self.test.plan_ms_per_step, 3),
        }


def eval_steps(cfg: C.RunConfig, num_test_settings: int) -> int:
    """Env steps of one evaluation (for progress bars)."""
    episodes = num_test_settings * cfg.eval.episodes_per_setting + cfg.eval.train_episodes
    return episodes * C.episode_length(cfg.eval.episode_length, cfg.env)


def evaluate_protocol(cfg: C.RunConfig, trainer, it: int, test_settings: list[dict], envs_cache: dict | None = None,
                      on_step: Callable[..., None] | None = None) -> Evaluated:
    """The evaluation after iteration ``it``: every test setting × ``eval.episodes_per_setting`` (reset seeds
    vary with ``it``) and ``eval.train_episodes`` train-split settings drawn once per run seed (the same
    settings at every iteration and for the oracle/random rows, so train-split returns compare per setting)."""
    advance = on_step or (lambda n: None)
    per = len(test_settings) * cfg.eval.episodes_per_setting
    test = evaluate_agent(cfg, trainer, "test", cfg.eval.episodes_per_setting, _seed(cfg.seed, it, 3),
                          test_settings, on_step=lambda n: advance(n * per), envs_cache=envs_cache)
    train_eval = None
    n_train = cfg.eval.train_episodes
    if n_train:
        settings = _random_train_settings(cfg, n_train, _seed(cfg.seed, 4))
        train_eval = evaluate_agent(cfg, trainer, "train", 1, _seed(cfg.seed, it, 5), settings,
                                    on_step=lambda n: advance(n * n_train))
    pred_error = None if trainer is None else trainer.one_step_error(TrajectoryStore(test.episodes))
    return Evaluated(test, train_eval, pred_error)


def _random_train_settings(cfg: C.RunConfig, count: int, seed: int) -> list[dict]:
    """``count`` confounder draws from the train split (the train-split evaluation episodes)."""
    sets = env_class(cfg.env).space.resolve("train")
    rng = np.random.default_rng(seed)
    return [draw(sets, rng) for _ in range(count)]


# ----------------------------------------------------------------------------------------------
# the run directory (the contract: domino.runs)
# ----------------------------------------------------------------------------------------------
def load_trainer_state(trainer, ckpt: dict, path: Path) -> None:
    """The checkpoint's trainer state into ``trainer``; RunDirError for a checkpoint of another kind or config."""
    if ckpt.get("kind") == "ppo" or not isinstance(ckpt.get("trainer"), dict) or "num_episodes" not in ckpt:
        raise RunDirError(f"{path} is not a model-based checkpoint (made by another command); rerun with --restart "
                          f"to start over")
    try:
        trainer.load_state_dict(ckpt["trainer"])
    except Exception as exc:  # noqa: BLE001  (shapes, keys: a checkpoint of another run)
        raise RunDirError(f"checkpoint {path} does not fit this run's config (its state does not load into this "
                          f"{trainer.config.method} model, {type(exc).__name__}); it belongs to another run: rerun "
                          f"with --restart to start over") from exc


# ----------------------------------------------------------------------------------------------
# Algorithm 1
# ----------------------------------------------------------------------------------------------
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
    bar = _Progress(enabled=progress, cfg=cfg, start=run.start, log=log)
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
                test_check = _plan_check(cfg, run.trainer, evaluated.test.episodes, _seed(cfg.seed, it, 7),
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


def _collect(run: _Run, it: int, envs: list, length: int, num_test_settings: int,
             bar: "_Progress") -> tuple[list[Episode], RolloutStats]:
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


def _update_model(run: _Run, bar: "_Progress", it: int, diagnostics: dict[str, Any]) -> list[dict[str, float]]:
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


def _plan_check(cfg: C.RunConfig, trainer, episodes: list[Episode], seed: int, time_limit: int) -> dict[str, Any]:
    """``instruments.plan_check`` of the loop's MPC agent on the trainer's model (a fresh agent seeded ``seed``)."""
    agent = make_agent(cfg, trainer, len(episodes), seed)
    return instruments.plan_check(agent, episodes, time_limit, env_info(cfg.env).reward_dims)


def _fresh_data_instruments(cfg: C.RunConfig, trainer, episodes: list[Episode], it: int,
                            time_limit: int) -> dict[str, Any]:
    """The model that planned ``episodes`` (not trained on them yet) scored on them: imagined vs real return and
    k-step errors of its plans (``plan_*``, ``kstep_*``), one-step NLL and MSE (``fresh_nll``, ``fresh_one_step_mse``)."""
    fresh = TrajectoryStore(episodes)
    return {**_plan_check(cfg, trainer, episodes, _seed(cfg.seed, it, 6), time_limit),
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


_ESTIMATE_AFTER = 5  # control steps of the first planning iteration timed before the per-iteration estimate


class _Progress:
    """Progress of ``train``: a rich bar in a terminal; one plain line per phase and iteration otherwise.

    Iterations are numbered from 0, as in metrics.jsonl (``iteration 9`` is the 10th and last of 10).
    """

    def __init__(self, enabled: bool, cfg: C.RunConfig, start: int, log: Callable[[str], None] = print) -> None:
        self.enabled, self.cfg, self.log = enabled, cfg, log
        self.tty = enabled and sys.stderr.isatty()
        self.task = None
        self.name, self.unit, self.info = "", "", ""
        self.t_start, self.start = time.perf_counter(), start
        if not self.tty:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(bar_width=24), MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
            console=Console(stderr=True),
        )
        self.progress.start()
        self.overall = self.progress.add_task(f"{cfg.method} {env_info(cfg.env).alias} iterations done",
                                              total=cfg.iterations, completed=start, rate="", info="")

    def message(self, text: str) -> None:
        if self.tty:
            self.progress.console.print(text, soft_wrap=True)  # never wrap (paths stay whole)
        elif self.enabled:
            self.log(text)

    def _end_phase(self) -> None:
        if not self.enabled or not self.name:
            return
        if self.tty:
            self.progress.remove_task(self.task)
        else:
            dt = time.perf_counter() - self.t0
            self.log(f"iteration {self.it} {self.name}: {self.count} {self.unit} in {dt:.1f} s "
                     f"({self.count / max(dt, 1e-9):.1f} {self.unit}/s){' ' + self.info if self.info else ''}")
        self.name = ""

    def phase(self, it: int, name: str, total: int) -> None:
        if not self.enabled:
            return
        self._end_phase()
        self.it, self.name, self.unit, self.info = it, name, "epochs" if name == "train" else "env steps", ""
        self.t0, self.count = time.perf_counter(), 0
        if self.tty:
            last = self.cfg.iterations - 1
            self.task = self.progress.add_task(f"  iteration {it} (of 0-{last}) {name}", total=total, rate="", info="")

    def advance(self, n: int, **info: float) -> None:
        if not self.enabled or not self.name:
            return
        self.count += n
        self.info = " ".join(f"{k}={v:.3g}" for k, v in info.items())
        if self.tty:
            rate = self.count / max(time.perf_counter() - self.t0, 1e-9)
            self.progress.update(self.task, advance=n, rate=f"{rate:7.1f} {self.unit}/s", info=self.info)

    def estimate(self, seconds_per_env_step: float, env_steps_per_iteration: int) -> None:
        """Say how long an iteration's planning will take, from the first timed control steps; warn past an hour."""
        if not self.enabled:
            return
        minutes = seconds_per_env_step * env_steps_per_iteration / 60.0
        text = (f"planning: {1e3 * seconds_per_env_step:.1f} ms per env step -> about {minutes:.1f} min of planning "
                f"per iteration ({env_steps_per_iteration} env steps of collection + evaluation; training comes on top)")
        if minutes > 60 and self.cfg.device == "cpu":
            text += (f"; WARNING: over an hour per iteration on CPU (preset {self.cfg.preset!r}): "
                     "consider --preset fast, or a GPU with --set device=cuda")
        self.message(text)

    def done(self, it: int, record: dict) -> None:
        if not self.enabled:
            return
        self._end_phase()
        evaluated = runs.evaluated(record)
        if self.tty:
            info = f"test {record['test_return']:.1f} train {record['train_return']:.1f}" if evaluated else ""
            self.progress.update(self.overall, completed=it + 1, info=info)
        left = self.cfg.iterations - 1 - it
        per_it = (time.perf_counter() - self.t_start) / (it + 1 - self.start)
        eta = f", ETA {left * per_it / 60:.1f} min for the {left} iteration(s) left" if left else ""
        numbers = (f"test_return {record['test_return']:.2f}  train_return {record['train_return']:.2f}  "
                   f"pred_error_test {record['pred_error_test']:.4g}" if evaluated
                   else f"not evaluated (eval.every {self.cfg.eval.every})")
        self.message(
            f"iteration {it} (of 0-{self.cfg.iterations - 1}) done: {numbers}  ({record['collect_s']:.0f}s collect, "
            f"{record['train_s']:.0f}s train, {record['eval_s']:.0f}s eval){eta}"
        )

    def close(self) -> None:
        if self.tty:
            self.progress.stop()


EVAL_OVERRIDABLE = ("planner.", "eval.", "torch_threads", "device")  # what a checkpoint leaves open at evaluation


def evaluate_run(run_dir: str | Path, split: str = "test", episodes: int | None = None, seed: int = 12345,
                 progress: bool = False, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate a run directory's last checkpoint on ``split`` (every setting); a JSON-able summary.

    ``overrides``: ``planner.*`` / ``eval.*`` values (``{"planner.horizon": 30}``) to plan with the trained model
    under another planner budget; the model, method and env are the checkpoint's (ConfigError otherwise)."""
    run_dir = Path(run_dir)
    if ppo.is_ppo_run(run_dir):  # `kind: ppo` in config.yaml: a `domino train-ppo` run
        if overrides:
            raise C.ConfigError("--set applies to model-based runs only (a PPO policy has no planner)")
        return ppo.evaluate_ppo_run(run_dir, split, episodes, seed, progress)
    cfg = _with_overrides(load_run_config(run_dir), overrides or {})
    if split not in ("test", "train"):
        raise RunDirError(f"unknown split {split!r}; valid splits: test, train")
    C.check_device(cfg.device)
    torch.set_num_threads(cfg.torch_threads)
    if C.is_baseline(cfg.method):  # oracle / random: no model to load
        trainer, iteration = None, 0
    else:
        ckpt = load_checkpoint(run_dir)
        if ckpt is None:
            raise RunDirError(f"{str(run_dir)!r} has no checkpoint yet (no completed iteration)")
        trainer = make_trainer(cfg)
        load_trainer_state(trainer, ckpt, run_dir / CHECKPOINT)
        iteration = ckpt["iteration"]
    n = episodes if episodes is not None else cfg.eval.episodes_per_setting
    if n < 1:
        raise RunDirError(f"--episodes must be >= 1, got {n}")
    result = evaluate_agent(cfg, trainer, split, n, seed)
    return {
        "run_dir": str(run_dir), "env": cfg.env, "method": cfg.method, "iteration": iteration,
        "split": split, "episodes_per_setting": n, "overrides": dict(overrides or {}), "mean_return": result.mean_return,
        "return_by_setting": result.by_setting,
        "pred_error": None if trainer is None else trainer.one_step_error(TrajectoryStore(result.episodes)),
        "instruments": None if trainer is None else _plan_check(cfg, trainer, result.episodes, seed,
                                                                C.episode_length(cfg.eval.episode_length, cfg.env)),
    }


def _with_overrides(cfg: C.RunConfig, overrides: Mapping[str, Any]) -> C.RunConfig:
    """``cfg`` with planner/eval values replaced, validated like a fresh config (``C.from_dict``)."""
    closed = [k for k in overrides if not k.startswith(EVAL_OVERRIDABLE)]
    if closed:
        raise C.ConfigError(f"cannot override {', '.join(closed)} at evaluation: the checkpoint fixes the model, "
                            f"method and env; planner.*, eval.*, torch_threads and device can be set")
    data = C.to_dict(cfg)
    for key, value in overrides.items():
        section, _, name = key.partition(".")
        if name:
            data[section] = {**data[section], name: value}
        else:
            data[key] = value
    return C.from_dict(data)

