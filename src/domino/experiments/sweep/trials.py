"""The trials of ``domino sweep``: every (env, method, seed) as a validated ``Trial`` with its run directory,
checked against an existing run directory before Ray starts, PPO trials and their encoder runs, and the two
rounds a sweep runs them in."""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

from domino import config as C
from domino.envs import env_info
from domino.experiments.sweep.config import Variant, _names, parse_seeds, ppo_method
from domino.planning.oracle import NoTrueDynamicsError, has_true_dynamics
from domino.runs import CONFIG, RunDirError, evaluated, load_run_config, read_metrics, run_name
from domino.training.ppo import (
    build_ppo_config,
    list_ppo_presets,
    load_encoder,
    load_ppo_config,
    ppo_to_dict,
    validate_ppo,
)


@dataclass(frozen=True)
class Trial:
    """One (env, method, seed) of a sweep and its run directory."""

    name: str  # "<alias>/<method>-<preset>-s<seed>" (a variant: "<alias>/<variant>-<preset>-s<seed>"), unique
    cfg: Any  # C.RunConfig; a PPO trial: domino.training.ppo.PPOConfig (``ppo+<m>``: without the encoder's weights yet)
    run_dir: Path
    variant: "Variant | None" = None  # the sweep config's variant this trial runs, if any
    encoder: Path | None = None  # ``ppo+<method>``: the model-based run directory whose encoder PPO reads

    @property
    def baseline(self) -> bool:
        return C.is_baseline(self.cfg.method)

    @property
    def ppo(self) -> bool:
        """A PPO trial (``domino train-ppo``) rather than a model-based or reference-agent one."""
        return getattr(self.cfg, "kind", None) == "ppo"


def _method_specs(methods: Any) -> list[tuple[str, str, Variant | None]]:
    """``methods`` (a comma-separated string, or a list of names and ``Variant``s) -> [(label, method, variant)]."""
    items = [methods] if isinstance(methods, (str, Variant)) else list(methods)
    out: list[tuple[str, str, Variant | None]] = []
    for item in items:
        if isinstance(item, Variant):
            out.append((item.name, item.method, item))
        else:
            out += [(m, m, None) for m in _names(item, "methods")]
    if not out:
        raise C.ConfigError("no methods given")
    return out


def default_ppo_preset(preset: str) -> str:
    """The PPO preset of a sweep whose (model-based) preset is ``preset``: the PPO preset of the same name where
    there is one (paper, fast, smoke), else fast."""
    return preset if preset in list_ppo_presets() else "fast"


def plan_trials(envs: Iterable[str] | str, methods: Iterable[str] | str, seeds: Any, preset: str,
                overrides: Mapping[str, Any] | None, out: str | Path, *, ppo_preset: str | None = None,
                ppo_overrides: Mapping[str, Any] | None = None, encoder_preset: str | None = None,
                encoder_seed: int | None = None, encoder_root: str | Path | None = None) -> list[Trial]:
    """Every (env, method, seed) as a validated Trial (ConfigError / UnknownEnvError / RunDirError for bad input).

    PPO methods (``ppo``, ``ppo+<method>``) use the PPO preset ``ppo_preset`` (default ``default_ppo_preset``)
    and ``ppo_overrides``; a ``ppo+<method>`` trial's encoder is the run directory
    ``<encoder_root>/<alias>/<method>-<encoder_preset>-s<encoder_seed>`` (defaults ``out``, ``preset``, the seed),
    checked by ``run_sweep`` (it may be a trial of the same sweep)."""
    out = Path(out).expanduser().absolute()
    enc_root = Path(encoder_root).expanduser().absolute() if encoder_root is not None else out
    seed_list = parse_seeds(seeds)
    if encoder_seed is not None:
        parse_seeds(encoder_seed)  # an int >= 0
    trials: list[Trial] = []
    seen: set[str] = set()
    for env in _names(envs, "envs"):
        alias = env_info(env).alias
        for _label, method, variant in _method_specs(methods):
            extra = dict(variant.overrides) if variant is not None else {}
            ppo = ppo_method(method)
            for seed in seed_list:
                if ppo is not None:
                    trial = _ppo_trial(env, alias, ppo, variant, seed, ppo_preset or default_ppo_preset(preset),
                                       {**dict(ppo_overrides or {}), **extra}, out,
                                       enc_root / alias / f"{ppo[1]}-{encoder_preset or preset}-s"
                                                          f"{seed if encoder_seed is None else int(encoder_seed)}")
                    if trial.name not in seen:
                        seen.add(trial.name)
                        _check_run_dir(trial)
                        trials.append(trial)
                    continue
                cfg = C.build_config(env, method, preset, seed, {**dict(overrides or {}), **extra})
                base = variant.name if variant is not None else cfg.method
                name = run_name(alias, base, cfg.preset, cfg.seed)
                if name in seen:  # e.g. "DOMINO" and "domino"
                    continue
                seen.add(name)
                if cfg.method == "oracle":
                    if not has_true_dynamics(cfg.env):
                        raise NoTrueDynamicsError(f"{cfg.env} has no true-dynamics model for the oracle agent")
                same = None  # the same run made under another name (equal configs: nothing to check)
                if variant is None and not (out / name / CONFIG).exists():
                    same = _same_run_dir(cfg, out / alias)
                trial = Trial(name, cfg, same or out / name, variant)
                if same is None:
                    _check_run_dir(trial)
                trials.append(trial)
    return trials


def _ppo_trial(env: str, alias: str, ppo: tuple[str, str | None], variant: Variant | None, seed: int,
               ppo_preset: str, overrides: Mapping[str, Any], out: Path, encoder: Path) -> Trial:
    """A PPO trial; for ``ppo+<method>`` its config names the encoder run but holds no encoder weights yet
    (``resolve_ppo`` loads them when the encoder run is finished)."""
    cfg = build_ppo_config(env, ppo_preset, seed, overrides)
    method, enc_method = ppo
    if enc_method is not None:
        cfg.method, cfg.encoder, cfg.encoder_method = method, str(encoder.resolve()), enc_method
    base = variant.name if variant is not None else method
    name = run_name(alias, base, cfg.preset, cfg.seed)
    return Trial(name, cfg, out / name, variant,
                 encoder if enc_method is not None else None)


def resolve_ppo(trial: Trial):
    """The full PPOConfig of a PPO trial: for ``ppo+<method>``, with the (finished) encoder run's config and last
    iteration, as ``domino train-ppo --encoder`` writes it; the run directory is checked against it (RunDirError:
    another config, or an unusable encoder run: another env, no context, ...)."""
    if trial.encoder is None:
        return trial.cfg
    loaded = load_encoder(trial.encoder, trial.cfg.env, trial.cfg.device)
    if loaded.method != trial.cfg.encoder_method:
        raise RunDirError(f"{trial.name}: encoder run {str(trial.encoder)!r} is a {loaded.method!r} run, not "
                          f"{trial.cfg.encoder_method!r}")
    full = copy.deepcopy(trial.cfg)  # as build_ppo_config(..., encoder=...) fills it
    full.encoder_iteration, full.encoder_config = loaded.iteration, loaded.config
    validate_ppo(full)
    _check_ppo_run_dir(trial, full)
    return full


def _same_run_dir(cfg: Any, alias_dir: Path) -> Path | None:
    """A run directory under ``alias_dir`` made at another preset with exactly ``cfg`` bar the preset's name (a
    sweep variant that a later preset names, a reference agent at another preset with the same planner), or None:
    the sweep's trial. (A variant at the trial's own preset is a named row of its own: ``load_runs``.) A longer
    run of that config counts where it holds the trial's iterations, the last of them evaluated: its first N
    iterations are the N-iteration run (the number of iterations changes nothing else the loop does), which
    ``domino report --at-steps`` scores there."""
    for run_dir in sorted(alias_dir.glob(f"*-s{cfg.seed}")) if alias_dir.is_dir() else ():
        try:
            saved = load_run_config(run_dir)
            if saved.preset == cfg.preset:
                continue
            if C.same_run(saved, cfg) or (saved.iterations > cfg.iterations and _holds(run_dir, cfg.iterations)
                                          and C.same_run(dataclasses.replace(saved, iterations=cfg.iterations), cfg)):
                return run_dir
        except (RunDirError, C.ConfigError):  # not a model-based run directory, or one this install cannot read
            continue
    return None


def _holds(run_dir: Path, iterations: int) -> bool:
    """Whether ``run_dir``'s metrics hold ``iterations`` iterations, the last of them evaluated."""
    records = read_metrics(run_dir)
    return len(records) >= iterations and evaluated(records[iterations - 1])


def _differing(saved: Mapping[str, Any], wanted: Mapping[str, Any]) -> list[str]:
    """The keys whose values differ between a run directory's saved config and the trial's (sorted)."""
    return [k for k in sorted(set(saved) | set(wanted)) if saved.get(k) != wanted.get(k)]


def _check_ppo_run_dir(trial: Trial, cfg=None) -> None:
    """A PPO trial's existing run directory must hold the same PPO config (``total_steps`` may differ: extend);
    without ``cfg`` (the encoder not loaded yet) the encoder's config and iteration are not compared."""
    if not (trial.run_dir / CONFIG).exists():
        return
    skip = {"total_steps": None} if cfg is not None else {"total_steps": None, "encoder_iteration": None,
                                                         "encoder_config": None}
    saved = {**ppo_to_dict(load_ppo_config(trial.run_dir)), **skip}  # RunDirError for a model-based directory
    wanted = {**ppo_to_dict(cfg if cfg is not None else trial.cfg), **skip}
    keys = _differing(saved, wanted)
    if keys:
        hint = (" (the encoder run changed since this PPO run started)" if set(keys) <= {"encoder_iteration", "encoder_config"}
                else "")
        raise RunDirError(f"run directory {str(trial.run_dir)!r} was made with another PPO config (differs in: "
                          f"{', '.join(keys)}){hint}; use another --out or the same --ppo-preset/--ppo-set")


def _check_run_dir(trial: Trial) -> None:
    """Refuse, before Ray starts, a run directory made with another config (``iterations`` may differ: extend;
    ``eval.every`` may differ: ``C.run_identity``)."""
    if trial.ppo:
        return _check_ppo_run_dir(trial)
    if not (trial.run_dir / CONFIG).exists():
        return
    saved = C.run_identity(C.to_dict(load_run_config(trial.run_dir)))
    wanted = C.run_identity(C.to_dict(trial.cfg))
    keys = _differing(saved, wanted)
    if keys:
        raise RunDirError(f"run directory {str(trial.run_dir)!r} was made with another config "
                          f"(differs in: {', '.join(keys)}); use another --out or the same --preset/--set")


def is_complete(trial: Trial) -> bool:
    """Whether the trial's run directory holds every iteration (one line for a baseline; a PPO run: every
    evaluation, ``PPOConfig.iterations``)."""
    return len(read_metrics(trial.run_dir)) >= trial.cfg.iterations


def schedule(trials: list[Trial], pending: list[Trial]) -> tuple[list[Trial], list[Trial]]:
    """The two rounds of a sweep's pending trials: ``ppo+<method>`` trials whose encoder run is a pending trial of
    the same sweep go second (after it); all others first. Raises ConfigError, before Ray starts, for a
    ``ppo+<method>`` trial whose encoder run is no trial of the sweep and is missing or unfinished."""
    by_dir = {t.run_dir.resolve(): t for t in trials}
    waiting = {t.run_dir.resolve() for t in pending}
    first, second = [], []
    for t in pending:
        if t.encoder is None:
            first.append(t)
            continue
        enc = t.encoder.resolve()
        if enc in waiting:
            second.append(t)
            continue
        if enc not in by_dir:
            method = t.cfg.encoder_method
            preset, seed = t.encoder.name.removeprefix(f"{method}-").rsplit("-s", 1)  # <method>-<preset>-s<seed>
            how = (f"train it first (`domino train --env {t.name.split('/')[0]} --method {method} --preset {preset} "
                   f"--seed {seed} --out {t.encoder}`)")
            if t.encoder.parent == t.run_dir.parent:
                how += f" or add method {method} to the sweep"
            if not (t.encoder / CONFIG).exists():
                raise C.ConfigError(f"{t.name}: its encoder run {str(t.encoder)!r} does not exist; {how}")
            done, total = len(read_metrics(t.encoder)), load_run_config(t.encoder).iterations
            if done < total:
                raise C.ConfigError(f"{t.name}: its encoder run {str(t.encoder)!r} is unfinished ({done} of {total} "
                                    f"iterations); finish it (`domino train --out {t.encoder}`)"
                                    + (f" or add method {method} to the sweep" if t.encoder.parent == t.run_dir.parent else ""))
        first.append(t)
    return first, second
