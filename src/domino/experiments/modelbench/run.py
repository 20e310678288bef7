"""One (method, seed) of ``domino modelbench`` (train on the fixed data, score it) and the whole benchmark:
configs, data, a pool of worker processes, resumable per-job results, the outputs."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import torch

from domino import config as C
from domino.config import closest
from domino.data.store import TrajectoryStore
from domino.envs import env_info
from domino.envs.sensitivity import confounder_effect
from domino.experiments.modelbench.data import DATA_VERSION, DataSpec, load_or_generate, run_buffer, split_by_setting
from domino.experiments.modelbench.gradients import encoder_grad_norms
from domino.experiments.modelbench.metrics import KS, evaluate_model, mean_metrics
from domino.experiments.modelbench.probes import history_probe, probe_scores
from domino.experiments.modelbench.summary import summarise, write_outputs
from domino.methods import METHODS
from domino.training.build import make_trainer
from domino.utils import atomic_write_text

DEFAULT_METHODS: tuple[str, ...] = ("vanilla", "cadm", "tmcl", "mino", "domino", "oracle-context")


def split_epochs(epochs: int, calls: int) -> list[int]:
    """``epochs`` spread over ``calls`` train() calls as evenly as possible (earlier calls get the extra)."""
    if calls < 1:
        raise ValueError(f"--calls must be >= 1, got {calls}")
    return [epochs // calls + (1 if i < epochs % calls else 0) for i in range(calls)]


def bench_trainer(trainer, train_store: TrajectoryStore, test_store: TrajectoryStore,
                  heldout_store: TrajectoryStore | None = None, calls: int = 2, ks: Iterable[int] = KS,
                  stride: int = 10, grad_batches: int = 4) -> dict[str, Any]:
    """Train ``trainer`` on ``train_store`` (``model.epochs`` over ``calls`` train() calls) and score it.

    Returns {"train": {...}, "settings": {env_key: metrics}, "test_mean": metrics averaged over the test
    settings (each weighs the same), "train_settings": metrics on ``heldout_store``, "probe", "grad_norms"}.
    """
    ks = tuple(ks)
    t0 = time.perf_counter()
    losses = []
    for n in split_epochs(trainer.config.epochs, calls):
        hist = trainer.train(train_store, epochs=n)
        if hist:
            losses.append(hist[-1])
    train_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    settings = {key: evaluate_model(trainer, s, ks, stride) for key, s in split_by_setting(test_store).items()}
    result: dict[str, Any] = {
        "train": {"seconds": train_s, "epochs": trainer.epochs_done, "calls": trainer.train_calls,
                  "steps": trainer.steps_done, "last_epoch_losses": losses},
        "settings": settings,
        "test_mean": mean_metrics(list(settings.values())),
        "train_settings": evaluate_model(trainer, heldout_store, ks, stride) if heldout_store is not None else None,
    }
    probe_stores = [test_store] + ([heldout_store] if heldout_store is not None else [])
    result["probe"] = probe_scores(trainer, probe_stores, centroid_store=test_store)
    result["grad_norms"] = encoder_grad_norms(trainer, train_store, grad_batches)
    result["eval_seconds"] = time.perf_counter() - t1
    return result


def _job(args: dict) -> dict:
    """Worker: one (method, seed) on the datasets in ``args`` (spawned process, one torch thread)."""
    torch.set_num_threads(int(args.get("threads", 1)))
    cfg = C.from_dict(args["cfg"])
    t0 = time.perf_counter()
    train = TrajectoryStore.load(args["train_dir"])
    test = TrajectoryStore.load(args["test_dir"])
    heldout = TrajectoryStore.load(args["heldout_dir"])
    trainer = make_trainer(cfg)
    res = bench_trainer(trainer, train, test, heldout, calls=args["calls"], ks=args["ks"], stride=args["stride"])
    res.update(method=cfg.method, seed=cfg.seed, wall_s=time.perf_counter() - t0)
    return res


def parse_seeds(text: str) -> list[int]:
    """"0-2" -> [0, 1, 2]; "0,3,5-6" -> [0, 3, 5, 6]."""
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part[1:]:
                lo, hi = part.split("-", 1) if not part.startswith("-") else (part, part)
                if int(hi) < int(lo):
                    raise ValueError
                seeds += list(range(int(lo), int(hi) + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise ValueError(f"malformed --seeds {text!r}; expected e.g. 0-2 or 0,1,2") from None
    if not seeds:
        raise ValueError(f"--seeds {text!r} names no seed")
    if min(seeds) < 0:
        raise ValueError(f"malformed --seeds {text!r}: seeds are >= 0")
    return sorted(dict.fromkeys(seeds))


def parse_methods(text: str | Sequence[str]) -> list[str]:
    items = [m.strip() for m in (text.split(",") if isinstance(text, str) else text) if m.strip()]
    if not items:
        raise ValueError(f"no method given for modelbench; valid: {', '.join(METHODS)}")
    return list(dict.fromkeys(closest(m, tuple(METHODS), "method") for m in items))  # case-insensitive


def default_methods() -> list[str]:
    return [m for m in DEFAULT_METHODS if m in METHODS]


def job_file(out: Path, job: dict[str, Any], data_id: str) -> Path:
    """``out/jobs/<method>-s<seed>-<hash>.json``: one (method, seed) result, named by everything that determines
    it (the data's key, or the buffer's path and size; the full config; the train calls, k-step horizons, stride)."""
    keyed = {"data": data_id, "version": DATA_VERSION, **{k: job[k] for k in ("cfg", "calls", "ks", "stride")}}
    digest = hashlib.sha256(json.dumps(keyed, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return Path(out) / "jobs" / f"{job['cfg']['method']}-s{job['cfg']['seed']}-{digest}.json"


def run_modelbench(
    env: str | None = None,
    methods: Sequence[str] | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    preset: str = "fast",
    overrides: dict[str, Any] | None = None,
    data: str | os.PathLike | None = None,
    out: str | os.PathLike | None = None,
    episodes: int = 60,
    episode_length: int = 200,
    test_episodes: int = 4,
    heldout_episodes: int = 16,
    settings: str = "corners",
    data_seed: int = 0,
    cache_dir: str | os.PathLike = "runs/modelbench/_data",
    jobs: int | None = None,
    calls: int = 2,
    episodes_per_setting: int = 1,
    ks: Sequence[int] = KS,
    stride: int = 10,
    log: Callable[[str], None] = lambda m: print(m, file=sys.stderr, flush=True),
    reuse: bool = True,
) -> dict[str, Any]:
    """Build the datasets, train/score every (method, seed), write modelbench.{json,md,png}; returns the JSON.

    Each finished (method, seed) is written to ``out/jobs/`` at once (see ``job_file``), so a killed benchmark
    resumes and a rerun with more seeds or methods into the same ``out`` trains only what is new; ``reuse=False``
    retrains everything.
    """
    t_start = time.perf_counter()
    methods = parse_methods(methods) if methods is not None else default_methods()
    overrides = dict(overrides or {})
    env_id, buffer = _bench_env(env, data)
    alias = env_info(env_id).alias
    configs = {(m, s): C.build_config(env_id, m, preset, s, overrides) for m in methods for s in seeds}  # validate first
    spec = DataSpec(env_id, episodes, episode_length, test_episodes, heldout_episodes, settings, seed=data_seed,
                    episodes_per_setting=episodes_per_setting).validate()
    _check_budget(configs, spec, calls, ks)
    root, stores = load_or_generate(spec, cache_dir, log)
    train_dir = buffer if data is not None else root / "train"
    fit_store = TrajectoryStore.load(buffer) if data is not None else stores["train"]  # what the models train on
    n_train = len(fit_store)
    out = Path(out) if out is not None else Path("runs/modelbench") / alias
    jobs = max(1, min(jobs if jobs is not None else min(2, os.cpu_count() or 1), len(configs)))
    any_cfg = next(iter(configs.values()))
    log(f"modelbench: {alias}, methods {', '.join(methods)}, seeds {list(seeds)}, preset {preset}, "
        f"epochs {any_cfg.model.epochs} in {calls} train() call(s), train data {n_train} episodes "
        f"({'run buffer ' + str(buffer) if data is not None else root}), {jobs} process(es) x 1 thread")
    history = max(int(c.model.history) for c in configs.values())  # the data's own probe first: seconds, no model
    window = history_probe([fit_store], history, score=None if data is not None else [stores["heldout"]])
    window["fit"] = "halves of the run's buffer" if data is not None else "the train data, scored on the held-out episodes"
    effect = confounder_effect(env_id)  # how much each confounder changes one step (no model)
    args = _job_args(configs, train_dir, root, calls, ks, stride)
    data_id = spec.key() if data is None else f"{Path(train_dir).resolve()}:{n_train}"
    results, reused = _run_jobs(args, out, data_id, reuse, jobs, ks, log)
    order = {(m, s): i for i, (m, s) in enumerate(configs)}
    results.sort(key=lambda r: order[(r["method"], r["seed"])])
    summary = summarise(results, methods, ks)
    payload = {
        "env": env_id, "alias": alias, "methods": methods, "seeds": list(seeds), "preset": preset,
        "overrides": overrides, "calls": calls, "ks": list(ks), "stride": stride,
        "data": {**dataclasses.asdict(spec), "dir": str(root), "train_source": str(train_dir),
                 "train_episodes": n_train,
                 "behaviour_policy": "even episodes uniform random in [-1, 1]; odd episodes AR(1) "
                                     f"a_t = {spec.rho} a_(t-1) + sqrt(1-{spec.rho}^2) {spec.sigma} eps, clipped"},
        "model": {m: C.to_dict(configs[(m, seeds[0])])["model"] for m in methods},
        "wall_s": time.perf_counter() - t_start, "jobs": jobs, "reused": reused,
        "summary": summary, "history_probe": window, "confounder_effect": effect, "runs": results,
    }
    write_outputs(payload, out)
    payload["out"] = str(out)
    return payload


def _bench_env(env: str | None, data: str | os.PathLike | None) -> tuple[str, Path | None]:
    """(the benchmark's env id, the buffer of the ``data`` run or None): ``env``, else the run's env."""
    run_env, buffer = None, None
    if data is not None:
        run_cfg, buffer = run_buffer(data)
        run_env = run_cfg.env
        if env is not None and env_info(env).id != run_env:
            raise ValueError(f"--env {env} differs from the run's env {run_env} (--data {data})")
    if env is None and run_env is None:
        raise ValueError("--env is required (or --data RUN_DIR, whose env is used)")
    return env_info(env if env is not None else run_env).id, buffer


def _check_budget(configs: dict, spec: DataSpec, calls: int, ks: Sequence[int]) -> None:
    """Refuse, before any data is generated, a bad ``calls`` and episodes too short for the k-step errors."""
    if calls < 1:
        raise ValueError(f"--calls must be >= 1, got {calls}")
    history = max(int(c.model.history) for c in configs.values())
    if ks and spec.episode_length < history + max(ks):  # no k-step start in an episode: nan scores, a failing plot
        raise ValueError(f"--episode-length {spec.episode_length} is too short for the {max(ks)}-step errors: need at "
                         f"least model.history + {max(ks)} = {history + max(ks)} steps")


def _job_args(configs: dict, train_dir: Path, root: Path, calls: int, ks: Sequence[int], stride: int) -> list[dict]:
    """The workers' arguments, longest jobs first (ria's P x P intervention, cadm's backward model, the
    contrastive methods, then tmcl), so the pool ends together."""
    cost = {"ria": 0, "cadm": 1, "domino": 2, "mino": 3, "tmcl": 4}
    ordered = sorted(configs.values(), key=lambda c: (cost.get(c.method, 5), c.seed))
    return [dict(cfg=C.to_dict(cfg), train_dir=str(train_dir), test_dir=str(root / "test"),
                 heldout_dir=str(root / "heldout"), calls=calls, ks=tuple(ks), stride=stride, threads=1)
            for cfg in ordered]


def _run_jobs(args: list[dict], out: Path, data_id: str, reuse: bool, jobs: int, ks: Sequence[int],
              log: Callable[[str], None]) -> tuple[list[dict], int]:
    """(every job's result, in the order they finished; how many were reused from ``out/jobs/``): the finished
    results reused, the others run (in a pool of ``jobs`` spawned processes) and written there one by one."""
    results: list[dict] = []
    files = {(a["cfg"]["method"], a["cfg"]["seed"]): job_file(out, a, data_id) for a in args}
    reused = [f for f in files.values() if f.exists()] if reuse else []
    if reused:
        log(f"modelbench: reusing {len(reused)} finished (method, seed) result(s) from {out / 'jobs'} "
            "(same data, config and budget; --fresh retrains them)")
    args = [a for a, f in zip(args, files.values()) if f not in reused]

    def done(res: dict, cached: bool = False) -> None:
        if not cached:
            atomic_write_text(files[(res["method"], res["seed"])], json.dumps(res))
        results.append(res)
        tm = res["test_mean"]
        log(f"modelbench: [{len(results)}/{len(files)}] {res['method']} seed {res['seed']}{' (reused)' if cached else ''}: "
            f"train {res['train']['seconds']:.0f} s, eval {res['eval_seconds']:.0f} s; one-step test {tm['one_step']:.4g} "
            f"({tm['x_zero_change']:.3g} x zero-change), {max(ks)}-step {tm['kstep'][str(max(ks))]:.4g}")

    for f in reused:
        done(json.loads(f.read_text()), cached=True)
    if jobs == 1 or len(args) <= 1:
        for a in args:
            done(_job(a))
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(jobs) as pool:
            for res in pool.imap_unordered(_job, args):
                done(res)
    return results, len(reused)
