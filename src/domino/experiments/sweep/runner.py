"""Running a sweep on Ray Tune: the trainable that trains (or evaluates) one run directory, the driver's log
callback, the two rounds of trials and the errors a sweep ends with. ``ray`` is imported where it is used (a
heavy import: the trainable's module is also what each Ray worker loads)."""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import torch
import yaml

from domino import config as C
from domino.experiments.baseline import run_baseline
from domino.experiments.sweep.cluster import _alive, _cores, start_ray
from domino.experiments.sweep.config import VARIANT_FILE
from domino.experiments.sweep.trials import Trial, is_complete, plan_trials, resolve_ppo, schedule
from domino.training import loop
from domino.training.ppo import ppo_from_dict, ppo_to_dict, train_ppo
from domino.utils import atomic_write_text


class SweepError(RuntimeError):
    """One or more trials failed after every retry."""


class SweepInterrupted(SweepError):
    """The sweep was stopped (Ctrl-C) with trials unfinished; running it again resumes them."""


def _exit_with_driver(driver_pid: int | None, interval: float = 0.5) -> None:
    """End this trial process when the sweep that started it is gone.

    Killing a sweep (SIGKILL of its process group) leaves Ray's worker processes, which sit in process groups
    of their own, running for a while; a trial that kept training its run directory would race the same
    directory in the restarted sweep. The worker's parent is the raylet: when it changes (the raylet died) or,
    for an embedded Ray, when the driver process has died, exit at once; the run directory resumes later.
    """
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(interval)
            if os.getppid() != parent or (driver_pid is not None and not _alive(driver_pid)):
                os._exit(1)

    threading.Thread(target=watch, name="domino-sweep-watchdog", daemon=True).start()


def _run_trial(config: dict, specs: dict) -> None:
    """The Tune trainable: train (or evaluate) one run directory, then report its last metrics line."""
    from ray import tune  # heavy and optional: only where Ray runs

    spec = specs[config["trial"]]
    _exit_with_driver(spec.get("driver_pid"))
    if spec.get("kind") == "ppo":
        cfg = ppo_from_dict(spec["cfg"])
    else:
        cfg = C.from_dict(spec["cfg"])
    threads = str(cfg.torch_threads)
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = threads
    torch.set_num_threads(cfg.torch_threads)
    log_path = Path(spec["log"])
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("a", buffering=1) as fh:
        def log(msg: str) -> None:
            fh.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}\n")

        log(f"trial {config['trial']} on pid {os.getpid()} ({threads} torch thread(s))")
        if spec.get("kind") == "ppo":
            records = train_ppo(cfg, spec["run_dir"], progress=False, log=log)
        elif C.is_baseline(cfg.method):
            records = run_baseline(cfg, spec["run_dir"], progress=False, log=log)
        else:
            records = loop.train(cfg, spec["run_dir"], progress=False, log=log)  # looked up per call (tests patch it)
        last = records[-1]
        log(f"done: iteration {last['iteration']}, test_return {last['test_return']}")
    tune.report({"iteration_done": last["iteration"], "test_return": last["test_return"],
                 "train_return": last["train_return"], "run_dir": spec["run_dir"]})


def _callback(log: Callable[[str], None], total: int):
    """A Tune callback that logs trial starts, retries, completions and failures on the driver."""
    from ray.tune import Callback  # heavy and optional: only where Ray runs

    class _Log(Callback):
        def __init__(self) -> None:
            self.done = 0
            self.t0 = time.perf_counter()

        def _name(self, trial) -> str:
            return trial.config.get("trial", str(trial))

        def on_trial_start(self, iteration, trials, trial, **info):
            log(f"  start   {self._name(trial)}")

        def on_trial_recover(self, iteration, trials, trial, **info):
            log(f"  retry   {self._name(trial)} (failed: {_first_line(trial.error_file)}); resuming from its run directory")

        def on_trial_complete(self, iteration, trials, trial, **info):
            self.done += 1
            ret = (trial.last_result or {}).get("test_return")
            ret_s = f"test_return {ret:.2f}" if isinstance(ret, (int, float)) else ""
            log(f"  done    {self._name(trial)} {ret_s} [{self.done}/{total}, {time.perf_counter() - self.t0:.0f} s]")

        def on_trial_error(self, iteration, trials, trial, **info):
            self.done += 1
            stored = Path(trial.path) / "error.txt" if getattr(trial, "path", None) else trial.error_file
            log(f"  FAILED  {self._name(trial)}: {_first_line(trial.error_file)} [{self.done}/{total}; "
                f"traceback: {stored}]")

    return _Log()


class _TuneStopMessages:
    """A logging filter for Tune's stop messages: ours instead of "Resume experiment with Tuner.restore(...)"
    (a sweep resumes by running it again), and a record that the stop happened."""

    def __init__(self) -> None:
        self.interrupted = False

    def filter(self, record) -> bool:
        msg = str(record.msg)
        if msg.startswith("Stop signal received"):
            self.interrupted = True
            record.msg, record.args = ("stopping the sweep (Ctrl-C again to stop at once); run the same command "
                                       "again to resume the unfinished trials"), ()
            return True
        return not msg.startswith(("Experiment has been interrupted", "Training has been interrupted",
                                   "Trials did not complete"))  # our own error line names them


def _first_line(error_file: str | None) -> str:
    """The exception line of a Tune error file (its last non-empty line), or '?'."""
    try:
        lines = [line.strip() for line in Path(error_file).read_text().splitlines() if line.strip()]  # type: ignore[arg-type]
        return lines[-1][:300] if lines else "?"
    except (OSError, TypeError):
        return "?"


def run_sweep(envs: Iterable[str] | str, methods: Iterable[str] | str, seeds: Any, preset: str = "paper",
              overrides: Mapping[str, Any] | None = None, out: str | Path = "runs", address: str | None = None,
              max_concurrent: int | None = None, max_failures: int = 2,
              log: Callable[[str], None] = print, *, ppo_preset: str | None = None,
              ppo_overrides: Mapping[str, Any] | None = None, encoder_preset: str | None = None,
              encoder_seed: int | None = None, encoder_root: str | Path | None = None) -> list[Path]:
    """Train every (env, method, seed) on Ray Tune, one run directory per trial; returns every run directory.

    Every config is validated (and existing run directories checked) before Ray starts; finished trials are
    skipped, unfinished ones resume from their checkpoints; a failed trial is retried ``max_failures`` times.
    ``ppo+<method>`` trials whose encoder run is a trial of this sweep run in a second round, once it has
    finished (the PPO keywords: see ``plan_trials``).
    Raises SweepError when a trial still fails, RayConnectionError when ``address`` cannot be reached.
    """
    out = Path(out).expanduser().absolute()
    if max_failures < 0:
        raise C.ConfigError(f"max_failures must be >= 0, got {max_failures}")
    if max_concurrent is not None and max_concurrent < 1:
        raise C.ConfigError(f"max_concurrent must be >= 1, got {max_concurrent}")
    trials = plan_trials(envs, methods, seeds, preset, overrides, out, ppo_preset=ppo_preset,
                         ppo_overrides=ppo_overrides, encoder_preset=encoder_preset, encoder_seed=encoder_seed,
                         encoder_root=encoder_root)
    threads = max(t.cfg.torch_threads for t in trials)
    cores = _cores()
    if address is None and threads > cores:
        raise C.ConfigError(f"torch_threads={threads} is more than this machine's {cores} cores; lower it or use --address")
    pending = [t for t in trials if not is_complete(t)]
    first, second = schedule(trials, pending)  # missing / unfinished encoder runs outside the sweep: an error here
    cfgs = {t.name: resolve_ppo(t) for t in first if t.ppo}  # loads and checks the encoders of the first round
    for t in trials:  # a variant's name, for `domino report` (its row label)
        if t.variant is not None:
            t.run_dir.mkdir(parents=True, exist_ok=True)
            atomic_write_text(t.run_dir / VARIANT_FILE, yaml.safe_dump(t.variant.as_dict(), sort_keys=False))
    _log_plan(trials, pending, preset, out, log)
    if not pending:
        return [t.run_dir for t in trials]
    _log_pending(pending, second, log)
    errors, not_started, interrupted = _run_rounds(first, second, trials, cfgs, out, address, threads, cores,
                                                   max_concurrent, max_failures, log)
    _raise_failures(trials, pending, errors, not_started, interrupted, max_failures, out)
    return [t.run_dir for t in trials]


def _log_plan(trials: list[Trial], pending: list[Trial], preset: str, out: Path, log: Callable[[str], None]) -> None:
    """The sweep's first lines: its trials (envs x methods x seeds, presets, folder) and the finished ones skipped."""
    finished = len(trials) - len(pending)
    ppo_presets = sorted({t.cfg.preset for t in trials if t.ppo})
    log(f"sweep: {len(trials)} trial{'s' if len(trials) != 1 else ''} ({', '.join(sorted({t.name.split('/')[0] for t in trials}))} x "
        f"{', '.join(dict.fromkeys(t.variant.name if t.variant else t.cfg.method for t in trials))} x seeds "
        f"{','.join(str(s) for s in dict.fromkeys(t.cfg.seed for t in trials))}, preset {preset!r}"
        + (f", PPO preset {', '.join(map(repr, ppo_presets))}" if ppo_presets else "") + f") under {out}")
    if finished:
        log(f"skipping {finished} finished trial{'s' if finished != 1 else ''}")


def _log_pending(pending: list[Trial], second: list[Trial], log: Callable[[str], None]) -> None:
    """The unfinished trials that resume from a checkpoint, and the PPO trials of the second round."""
    resumed = sum((t.run_dir / "checkpoint.pt").exists() for t in pending)
    if resumed:
        log(f"resuming {resumed} unfinished trial{'s' if resumed != 1 else ''} from "
            f"{'their checkpoints' if resumed != 1 else 'its checkpoint'}")
    if second:
        log(f"then {len(second)} PPO trial{'s' if len(second) != 1 else ''} after the encoder run{'s' if len(second) != 1 else ''} "
            f"this sweep trains: {', '.join(t.name for t in second)}")


def _run_rounds(first: list[Trial], second: list[Trial], trials: list[Trial], cfgs: dict[str, Any], out: Path,
                address: str | None, threads: int, cores: int, max_concurrent: int | None, max_failures: int,
                log: Callable[[str], None]) -> tuple[list, list[str], bool]:
    """Start (or reach) Ray and run the two rounds of trials: (the results with errors, the second-round trials
    not started, whether the sweep was interrupted). Shuts down a Ray this call started."""
    t_ray = time.perf_counter()
    started = start_ray(address)
    import ray  # heavy and optional: only once the sweep runs (start_ray has imported it)

    errors: list = []
    not_started: list[str] = []
    interrupted = False
    try:
        cluster_cpus = int(ray.cluster_resources().get("CPU", cores))
        slots = max(1, cluster_cpus // threads)
        where = f"Ray cluster at {address}" if address else "an embedded local Ray"
        ready_s = time.perf_counter() - t_ray
        rounds = [first, second]
        for i, round_ in enumerate(rounds):
            if i == 1:  # the PPO trials whose encoders the first round trained
                if interrupted:
                    break
                round_ = _second_round(round_, trials, cfgs, not_started, log)
            if not round_:
                continue
            concurrent = min(len(round_), max_concurrent or slots, slots)
            log(f"running {len(round_)} trial{'s' if len(round_) != 1 else ''} on {where} ({cluster_cpus} CPUs; "
                f"{concurrent} at a time x {threads} torch thread(s); up to {max_failures} retr{'ies' if max_failures != 1 else 'y'} "
                f"per trial; Ray ready in {ready_s:.1f} s)" if i == 0 or not first else
                f"running {len(round_)} PPO trial{'s' if len(round_) != 1 else ''} whose encoder runs are done "
                f"({concurrent} at a time)")
            round_errors, interrupted = _fit(round_, cfgs, out, address, threads, concurrent, max_failures, log,
                                             suffix="" if i == 0 else "-ppo")
            errors += round_errors
    finally:
        if started:
            ray.shutdown()
    return errors, not_started, interrupted


def _second_round(round_: list[Trial], trials: list[Trial], cfgs: dict[str, Any], not_started: list[str],
                  log: Callable[[str], None]) -> list[Trial]:
    """The second-round PPO trials whose encoder trial finished, their configs resolved into ``cfgs``; the others
    are appended to ``not_started`` with the reason, and logged."""
    ready = []
    for t in round_:
        enc = next((e for e in trials if e.run_dir.resolve() == t.encoder.resolve()), None)
        if enc is not None and not is_complete(enc):
            not_started.append(f"{t.name} (its encoder trial {enc.name} did not finish)")
            continue
        try:
            cfgs[t.name] = resolve_ppo(t)
        except Exception as exc:  # noqa: BLE001 - reported with the failed trials
            not_started.append(f"{t.name} ({str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__})")
            continue
        ready.append(t)
    for line in not_started:
        log(f"  not started: {line}")
    return ready


def _raise_failures(trials: list[Trial], pending: list[Trial], errors: list, not_started: list[str],
                    interrupted: bool, max_failures: int, out: Path) -> None:
    """SweepInterrupted / SweepError when a pending trial is unfinished or failed after every retry."""
    failed = [t for t in pending if not is_complete(t)]
    if failed and interrupted and not errors:
        raise SweepInterrupted(f"interrupted with {len(failed)} of {len(trials)} trials unfinished "
                               f"({', '.join(t.name for t in failed)}); run the same command again to resume them")
    if errors or failed:
        names = [t.name for t in failed] or [str(r.path) for r in errors]
        first_line = (str(errors[0].error).strip().splitlines()[-1][:200] if errors else
                      not_started[0] if not_started else "incomplete run directory")
        raise SweepError(f"{len(names)} trial(s) failed after {max_failures} retr{'ies' if max_failures != 1 else 'y'}: "
                         f"{', '.join(names)} ({first_line}); logs under {out / '_ray' / 'logs'}; "
                         f"run the same sweep again to resume them")


def _fit(trials: list[Trial], cfgs: Mapping[str, Any], out: Path, address: str | None, threads: int, concurrent: int,
         max_failures: int, log: Callable[[str], None], suffix: str = "") -> tuple[list, bool]:
    """One Tune run over ``trials`` (Ray already started): (the results with errors, whether it was interrupted).
    ``cfgs``: the resolved PPOConfig of each PPO trial (``resolve_ppo``)."""
    from ray import tune  # heavy and optional: only where Ray runs

    def spec(t: Trial) -> dict:
        if t.ppo:
            cfg, kind = ppo_to_dict(cfgs[t.name]), "ppo"
        else:
            cfg, kind = C.to_dict(t.cfg), "model"
        return {"cfg": cfg, "kind": kind, "run_dir": str(t.run_dir),
                "log": str(out / "_ray" / "logs" / f"{t.name.replace('/', '_')}.log"),
                "driver_pid": None if address else os.getpid()}

    specs = {t.name: spec(t) for t in trials}
    trainable = tune.with_resources(tune.with_parameters(_run_trial, specs=specs), {"cpu": threads})
    dirname = lambda trial: trial.config["trial"].replace("/", "_")  # noqa: E731
    tuner = tune.Tuner(
        trainable,
        param_space={"trial": tune.grid_search([t.name for t in trials])},
        tune_config=tune.TuneConfig(max_concurrent_trials=concurrent, trial_name_creator=dirname,
                                    trial_dirname_creator=dirname),
        run_config=tune.RunConfig(
            name=f"sweep-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}{suffix}",
            storage_path=str(out / "_ray"),
            failure_config=tune.FailureConfig(max_failures=max_failures),
            verbose=0,
            callbacks=[_callback(log, len(trials))],
        ),
    )
    stop_messages = _TuneStopMessages()
    tune_logger = logging.getLogger("ray.tune.tune")
    tune_logger.addFilter(stop_messages)
    try:
        results = tuner.fit()
    finally:
        tune_logger.removeFilter(stop_messages)
    return [r for r in results if r.error is not None], stop_messages.interrupted
