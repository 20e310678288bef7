"""Typed run configuration, YAML presets and dotted ``--set a.b=c`` overrides, validated on load."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from domino.planning.cem import CEMConfig

PRESET_DIR = Path(__file__).parent / "presets"


class ConfigError(ValueError):
    """A bad preset name, override or config value."""


# Reference agents that need no learned model (``domino baseline``): CEM on the env's true dynamics at
# the run's planner budget (the ceiling at that budget) and uniform random actions (the floor).
BASELINE_AGENTS: tuple[str, ...] = ("oracle", "random")


def is_baseline(method: str) -> bool:
    """True for the reference agents ``oracle`` and ``random`` (no model, one evaluation)."""
    return method in BASELINE_AGENTS


def canonical_method(name: str) -> str:
    """A method or reference-agent name, case-insensitive (``DOMINO`` -> ``domino``); ConfigError with a
    "did you mean" for a near miss."""
    import difflib

    from domino.methods import METHODS

    valid = (*METHODS, *BASELINE_AGENTS)
    key = str(name).strip().lower().replace("_", "-")
    if key in valid:
        return key
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
    hint = f"did you mean {close[0]!r}? " if close else ""
    raise ConfigError(f"unknown method {name!r}; {hint}valid methods: {', '.join(METHODS)} "
                      f"(reference agents for `domino baseline`: {', '.join(BASELINE_AGENTS)})")


def closest(name: str, valid: "tuple[str, ...] | list[str]", what: str) -> str:
    """``name`` among ``valid``, case-insensitive (``ORACLE`` -> ``oracle``); ConfigError with a "did you mean" for
    a near miss and the valid names otherwise."""
    import difflib

    key = str(name).strip().lower().replace("_", "-")
    lowered = {v.lower(): v for v in valid}
    if key in lowered:
        return lowered[key]
    close = difflib.get_close_matches(key, list(lowered), n=1, cutoff=0.6)
    hint = f"did you mean {lowered[close[0]]!r}? " if close else ""
    raise ConfigError(f"unknown {what} {name!r}; {hint}valid {what}s: {', '.join(valid)}")


def canonical_agent(name: str) -> str:
    """A reference agent of ``domino baseline`` (oracle, random), case-insensitive."""
    return closest(name, BASELINE_AGENTS, "agent")


@dataclass
class CollectConfig:
    """Data collection per iteration (Algorithm 1, 'collect training samples')."""

    episodes: int = 10  # appendix D.1: 10 trajectories per iteration
    episode_length: int | str = 200  # appendix D.1: 200 steps; "env" = the env's step limit; "reference" = the release's
    num_envs: int = 10  # episodes collected in parallel (planning batched across them)
    random_first_iteration: bool = True  # iteration 0 acts uniformly at random (release)


@dataclass
class PlannerConfig(CEMConfig):
    """CEM-MPC: CEM's values (appendix D.1: 200 candidates, horizon 30; the rest from the release) + the agent's.

    ``kind`` (cem | icem), ``noise_beta``, ``population_decay``, ``keep_elites`` and ``execute`` are the
    planner's (``CEMConfig``); ``propagation`` is how the agent rolls candidates through the ensemble.
    """

    particles: int = 20  # TS-inf: particles / ensemble_size per member
    propagation: str = "ts_inf"  # "ts_inf" (PETS particles), "mean" (one noise-free rollout per member), "average"
    head_selection: str = "adaptive"  # "adaptive" (appendix D.4) or "average"
    adapt_window: int = 10  # last real transitions used to pick the head
    precision: str = "fp32"  # "fp32", "medium" (matmul precision hint) or "bf16" (bfloat16 autocast of the imagined step)
    compile: bool = False  # torch.compile the imagined rollout


@dataclass
class EvalConfig:
    """Evaluation after every iteration, on the test split (every setting) and on the train split."""

    episodes_per_setting: int = 1
    episode_length: int | str = 200
    train_episodes: int = 4  # train-split episodes (random settings); 0 = skip
    # "grid" = every combination of the test values; "corners" = every confounder's min/max only (pinned);
    # "groups" = the release's protocol: combinations of each confounder's below-/above-train-range groups,
    # values drawn from the group at each reset (Pendulum: mass, length in {0.5, 0.7} or {1.3, 1.5} -> 4 settings)
    settings: str = "grid"


@dataclass
class RunConfig:
    """Everything that defines a run; ``config.yaml`` in a run directory is this, resolved."""

    env: str = "domino/Pendulum-m-l-v0"
    method: str = "domino"
    preset: str = "paper"
    seed: int = 0
    iterations: int = 10  # appendix D.1
    torch_threads: int = 1  # one torch thread per run (sweeps run several runs side by side)
    device: str = "cpu"
    collect: CollectConfig = field(default_factory=CollectConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    model: dict[str, Any] = field(default_factory=dict)  # ModelConfig fields (resolved by methods.model_config)


def list_presets(directory: Path = PRESET_DIR) -> list[str]:
    return sorted(p.stem for p in Path(directory).glob("*.yaml"))


def load_preset(name: str, directory: Path = PRESET_DIR, what: str = "preset") -> dict[str, Any]:
    """A preset's dotted overrides (e.g. ``{"planner.horizon": 30}``) from ``directory/<name>.yaml``."""
    path = Path(directory) / f"{name}.yaml"
    if not path.exists():
        raise ConfigError(f"unknown {what} {name!r}; valid {what}s: {', '.join(list_presets(directory))}")
    data = yaml.safe_load(path.read_text()) or {}
    return flatten({k: v for k, v in data.items() if k != "description"})


def preset_description(name: str) -> str:
    data = yaml.safe_load((PRESET_DIR / f"{name}.yaml").read_text()) or {}
    return str(data.get("description", "")).strip()


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"planner": {"horizon": 30}}`` -> ``{"planner.horizon": 30}``."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["planner.horizon=20", "model.lr=1e-3"]`` -> dict, values parsed as YAML scalars."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise ConfigError(f"malformed --set {item!r}; expected KEY=VALUE, e.g. planner.horizon=20")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError as exc:
            raise ConfigError(f"malformed value in --set {item!r}: {exc}".splitlines()[0]) from exc
        if isinstance(value, str):  # YAML 1.1 reads "3e-4" as a string; people mean the number
            try:
                value = float(value)
            except ValueError:
                pass
        out[key] = value
    return out


def _apply(cfg: RunConfig, key: str, value: Any) -> None:
    """Set one dotted key on ``cfg``, keeping the field's declared type."""
    section, _, name = key.partition(".")
    if section == "model":
        if not name:
            raise ConfigError("--set model needs a field, e.g. model.lr=1e-3")
        cfg.model[name] = value
        return
    target, attr = (cfg, section) if not name else (getattr(cfg, section, None), name)
    fields = {f.name: f for f in dataclasses.fields(target)} if dataclasses.is_dataclass(target) else {}
    if attr not in fields or dataclasses.is_dataclass(getattr(target, attr)) or "." in attr:
        where = f"{section} keys" if name and fields else "keys"
        valid = sorted(fields) if name and fields else [f.name for f in dataclasses.fields(RunConfig)]
        raise ConfigError(f"unknown config key {key!r}; valid {where}: {', '.join(valid)}")
    setattr(target, attr, coerce(key, fields[attr].type, value))


_TYPES = {"int": int, "float": (int, float), "bool": bool, "str": str, "list": list, "dict": dict, "None": type(None)}
_NAMES = {"int": "an integer", "float": "a float", "bool": "a boolean (true/false)", "str": "a string", "list": "a list",
          "dict": "a mapping", "None": "null"}
SEED_MAX = 2**31 - 1


def _is(value: Any, t: type | tuple) -> bool:
    return isinstance(value, t) and not (isinstance(value, bool) and t is not bool)


def coerce(key: str, annotation: str, value: Any) -> Any:
    """Check ``value`` against the field annotation (``"int"``, ``"int | str"``, ``"tuple[float, ...]"``, ...); ints
    pass as floats. ConfigError naming the key: ``model.lr: expected a float, got 'abc'``."""
    text = str(annotation).strip()
    if text.startswith("tuple[") and text.endswith(", ...]"):  # a tuple field: a list (YAML) or tuple of that type
        inner = text[len("tuple["):-len(", ...]")].strip()
        t = _TYPES.get(inner)
        if t is None or (isinstance(value, (list, tuple)) and all(_is(v, t) for v in value)):
            return [float(v) for v in value] if inner == "float" else value
        raise ConfigError(f"{key}: expected a list of {_NAMES[inner].split(' ', 1)[1]}s, got {value!r}")
    names = [t.strip() for t in text.split("|") if t.strip() in _TYPES]
    if names and not any(_is(value, _TYPES[t]) for t in names):
        raise ConfigError(f"{key}: expected {' or '.join(_NAMES[t] for t in names)}, got {value!r}")
    return float(value) if text == "float" else value


def check_types(obj: Any, prefix: str = "") -> None:
    """Every field of a config dataclass (nested ones included) against its annotation (ConfigError naming the
    dotted key); the ``model`` mapping of a RunConfig against ModelConfig's fields."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            check_types(value, f"{prefix}{f.name}.")
        elif f.name == "model" and isinstance(obj, RunConfig):
            if not isinstance(value, dict):
                raise ConfigError(f"model: expected a mapping of model fields, got {value!r}")
            from domino.methods import ModelConfig

            types = {mf.name: str(mf.type) for mf in dataclasses.fields(ModelConfig)}
            for name, v in value.items():
                if name in types:
                    coerce(f"model.{name}", types[name], v)
        else:
            coerce(f"{prefix}{f.name}", str(f.type), value)


def check_seed(seed: Any, key: str = "seed") -> int:
    """A run seed: an integer in [0, 2**31 - 1] (ConfigError naming ``key`` otherwise)."""
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"{key}: expected an integer in [0, {SEED_MAX}], got {seed!r}")
    if not 0 <= seed <= SEED_MAX:
        raise ConfigError(f"{key} must be in [0, {SEED_MAX}], got {seed}")
    return seed


def check_device(device: Any, key: str = "device") -> None:
    """Refuse a device this machine does not have (``device=cuda`` without a visible CUDA GPU)."""
    if device == "cpu":
        return
    if device != "cuda":
        raise ConfigError(f"{key} must be one of cpu, cuda, got {device!r}")
    import torch

    if not torch.cuda.is_available():
        raise ConfigError(f"{key}={device!r} is not available on this machine (torch sees no CUDA GPU); use {key}=cpu")


def build_config(
    env: str,
    method: str,
    preset: str = "paper",
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
) -> RunConfig:
    """Defaults (the appendix) <- preset <- ``--set`` overrides; validated.

    For the reference agents (``oracle``, ``random``) ``model.*`` values do not apply (there is no model)
    and are dropped, and ``iterations`` is 1: they are evaluated once, with the run's planner and protocol.
    """
    from domino.envs import env_info
    from domino.envs.registry import env_class

    check_seed(seed)
    info = env_info(env)
    method = canonical_method(method)
    cfg = RunConfig(env=info.id, method=method, preset=preset, seed=seed)
    baseline = is_baseline(method)
    for key, value in {**load_preset(preset), **(overrides or {})}.items():
        if baseline and (key.startswith("model.") or key == "iterations"):
            continue
        _apply(cfg, key, value)
    if baseline:
        cfg.iterations = 1
        validate(cfg)
        check_device(cfg.device)
        return cfg
    # N defaults to the number of confounders of the env (reference-notes §1; appendix E.3 varies it)
    cfg.model.setdefault("num_contexts", len(env_class(info.id).space.names))
    validate(cfg)
    check_device(cfg.device)
    cfg.model = resolved_model(cfg)  # config.yaml holds every model value, not just the overrides
    return cfg


def resolved_model(cfg: RunConfig) -> dict[str, Any]:
    """Every ModelConfig field of the run (YAML-friendly: tuples as lists, no ``method``)."""
    from domino.methods import model_config

    full = dataclasses.asdict(model_config(cfg.method, **cfg.model))
    return {k: list(v) if isinstance(v, tuple) else v for k, v in full.items() if k != "method"}


def validate(cfg: RunConfig) -> None:
    """Raise ConfigError for values that cannot run (wrong types first, each naming its key)."""
    from domino.methods import METHODS, model_config

    check_types(cfg)
    check_seed(cfg.seed)
    if is_baseline(cfg.method):
        if cfg.model:
            raise ConfigError(f"the {cfg.method!r} agent has no model, but the config has model values")
    else:
        try:
            model_config(cfg.method, **cfg.model)
        except (TypeError, ValueError) as exc:
            msg = str(exc).splitlines()[0]
            if cfg.method not in METHODS:
                msg = f"unknown method {cfg.method!r}; valid methods: {', '.join(METHODS)} (reference agents: {', '.join(BASELINE_AGENTS)})"
            raise ConfigError(msg) from exc
    positive = {
        "iterations": cfg.iterations, "torch_threads": cfg.torch_threads,
        "collect.episodes": cfg.collect.episodes, "collect.num_envs": cfg.collect.num_envs,
        "planner.population": cfg.planner.population, "planner.horizon": cfg.planner.horizon,
        "planner.iterations": cfg.planner.iterations, "planner.elites": cfg.planner.elites,
        "planner.particles": cfg.planner.particles, "planner.adapt_window": cfg.planner.adapt_window,
        "eval.episodes_per_setting": cfg.eval.episodes_per_setting,
    }
    for key, value in positive.items():
        if value < 1:
            raise ConfigError(f"{key} must be >= 1, got {value}")
    if cfg.eval.train_episodes < 0:
        raise ConfigError(f"eval.train_episodes must be >= 0, got {cfg.eval.train_episodes}")
    if cfg.planner.elites > cfg.planner.population:
        raise ConfigError(f"planner.elites ({cfg.planner.elites}) must be <= planner.population ({cfg.planner.population})")
    if not 0.0 <= cfg.planner.alpha < 1.0:
        raise ConfigError(f"planner.alpha must be in [0, 1), got {cfg.planner.alpha}")
    if not cfg.planner.init_var > 0.0:
        raise ConfigError(f"planner.init_var must be > 0, got {cfg.planner.init_var}")
    if not cfg.planner.noise_beta >= 0.0:
        raise ConfigError(f"planner.noise_beta must be >= 0 (0 = white noise), got {cfg.planner.noise_beta}")
    if not cfg.planner.population_decay >= 1.0:
        raise ConfigError(f"planner.population_decay must be >= 1 (1 = no decay), got {cfg.planner.population_decay}")
    if not 0.0 <= cfg.planner.keep_elites <= 1.0:
        raise ConfigError(f"planner.keep_elites must be a fraction in [0, 1], got {cfg.planner.keep_elites}")
    choices = {
        "planner.head_selection": (cfg.planner.head_selection, ("adaptive", "average")),
        "planner.kind": (cfg.planner.kind, ("cem", "icem")),
        "planner.execute": (cfg.planner.execute, ("auto", "best", "mean")),
        "planner.propagation": (cfg.planner.propagation, ("ts_inf", "mean", "average")),
        "planner.precision": (cfg.planner.precision, ("fp32", "medium", "bf16")),
        "eval.settings": (cfg.eval.settings, ("grid", "corners", "groups")),
        "device": (cfg.device, ("cpu", "cuda")),
    }
    for key, (value, valid) in choices.items():
        if value not in valid:
            raise ConfigError(f"{key} must be one of {', '.join(valid)}, got {value!r}")
    for key, value in (("collect.episode_length", cfg.collect.episode_length), ("eval.episode_length", cfg.eval.episode_length)):
        if not ((isinstance(value, int) and not isinstance(value, bool) and value >= 1) or value in ("env", "reference")):
            raise ConfigError(f"{key} must be a positive integer, 'env' or 'reference', got {value!r}")


# The release's episode lengths (reference-notes §1): 1000 steps, 500 for Hopper/CartPole/Pendulum.
REFERENCE_EPISODE_LENGTH = {"Hopper": 500, "CartPoleSwingUp": 500, "Pendulum": 500}


def episode_length(setting: int | str, env_id: str) -> int:
    """Resolve ``200`` / ``"env"`` / ``"reference"`` to a number of steps for ``env_id``."""
    from domino.envs import env_info

    info = env_info(env_id)
    if setting == "env":
        return info.max_episode_steps
    if setting == "reference":
        family = info.id.removeprefix("domino/").split("-")[0]
        return REFERENCE_EPISODE_LENGTH.get(family, 1000)
    return int(setting)


def to_dict(cfg: RunConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def from_dict(data: Mapping[str, Any]) -> RunConfig:
    """Inverse of ``to_dict`` (for ``config.yaml``); unknown keys are an error."""
    data = dict(data)
    classes = {"collect": CollectConfig, "planner": PlannerConfig, "eval": EvalConfig}
    for f in dataclasses.fields(RunConfig):  # types before construction (PlannerConfig's __post_init__ converts)
        if f.name in classes and isinstance(data.get(f.name), Mapping):
            section = {g.name: g for g in dataclasses.fields(classes[f.name])}
            for key, value in data[f.name].items():
                if key in section:
                    coerce(f"{f.name}.{key}", str(section[key].type), value)
        elif f.name not in classes and f.name != "model" and f.name in data:
            coerce(f.name, str(f.type), data[f.name])
    try:
        sections = {
            "collect": CollectConfig(**data.pop("collect", {})),
            "planner": PlannerConfig(**data.pop("planner", {})),
            "eval": EvalConfig(**data.pop("eval", {})),
        }
        cfg = RunConfig(**data, **sections)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"invalid config: {exc}") from exc
    validate(cfg)
    return cfg


def preset_table(env: str = "domino/HalfCheetah-m-d-v0", method: str = "domino") -> str:
    """Markdown: every config value (rows) under every preset (columns), for the README."""
    presets = ["paper", "reference-code", "fast", "demo", "smoke"]
    presets += [p for p in list_presets() if p not in presets]
    flat = {}
    for name in presets:
        d = to_dict(build_config(env, method, name))
        flat[name] = {k: v for k, v in flatten(d).items() if k not in ("env", "method", "preset", "seed")}
    keys = list(flat["paper"])
    fmt = lambda v: "[" + ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v) + "]" if isinstance(v, list) else (f"{v:g}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = ["| key | " + " | ".join(presets) + " |", "|---|" + "---|" * len(presets)]
    for key in keys:
        vals = [fmt(flat[p][key]) for p in presets]
        cells = [v if i == 0 or v != vals[0] else "·" for i, v in enumerate(vals)]
        lines.append(f"| `{key}` | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
