"""The typed run configuration: presets and dotted ``--set a.b=c`` overrides, parsed and validated once.

A run's values take one trip: preset + ``--set`` (dotted keys) -> grouped by section, each value checked
against its field's annotation (naming the key) -> each section built once as its typed dataclass, which
validates itself from its owning module's valid values (``CEMConfig``: ``planning.cem``; ``PlannerConfig``:
``planning.agent``; ``ModelConfig``: ``methods``; ``CollectConfig`` / ``EvalConfig``: here) -> the checks
that span sections (:func:`check_run`). ``config.yaml`` is :func:`to_dict` of the result (one flat
``planner`` section: the optimiser's keys, then the agent's); :func:`from_dict` takes the same trip back.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import torch
import yaml

from domino.envs import env_info
from domino.envs.registry import env_class
from domino.methods import METHODS, ModelConfig, model_config
from domino.planning.agent import PlannerConfig
from domino.planning.cem import CEMConfig
from domino.presets import PRESET_DIR, list_presets
from domino.training.rollout import SETTING_MODES


class ConfigError(ValueError):
    """A bad preset name, override or config value."""


# Reference agents that need no learned model (``domino baseline``): CEM on the env's true dynamics at
# the run's planner budget (the ceiling at that budget) and uniform random actions (the floor).
BASELINE_AGENTS: tuple[str, ...] = ("oracle", "random")
DEVICES = ("cpu", "cuda")
EPISODE_LENGTHS = ("env", "reference")  # besides a number of steps: the env's step limit, the release's length


def is_baseline(method: str) -> bool:
    """True for the reference agents ``oracle`` and ``random`` (no model, one evaluation)."""
    return method in BASELINE_AGENTS


def canonical_method(name: str) -> str:
    """A method or reference-agent name, case-insensitive (``DOMINO`` -> ``domino``); ConfigError with a
    "did you mean" for a near miss."""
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


def _episode_length_ok(value: Any) -> bool:
    return (isinstance(value, int) and not isinstance(value, bool) and value >= 1) or value in EPISODE_LENGTHS


@dataclass
class CollectConfig:
    """Data collection per iteration (Algorithm 1, 'collect training samples')."""

    episodes: int = 10  # appendix D.1: 10 trajectories per iteration
    episode_length: int | str = 200  # appendix D.1: 200 steps; "env" = the env's step limit; "reference" = the release's
    num_envs: int = 10  # episodes collected in parallel (planning batched across them)
    random_first_iteration: bool = True  # iteration 0 acts uniformly at random (release)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> "CollectConfig":
        for name in ("episodes", "num_envs"):
            if getattr(self, name) < 1:
                raise ConfigError(f"collect.{name} must be >= 1, got {getattr(self, name)}")
        if not _episode_length_ok(self.episode_length):
            raise ConfigError(f"collect.episode_length must be a positive integer, 'env' or 'reference', "
                              f"got {self.episode_length!r}")
        return self


@dataclass
class EvalConfig:
    """Evaluation after an iteration (every ``every``-th and the last), on the test split (every setting) and on
    the train split."""

    episodes_per_setting: int = 1
    episode_length: int | str = 200
    train_episodes: int = 4  # train-split episodes (random settings); 0 = skip
    # "grid" = every combination of the test values; "corners" = every confounder's min/max only (pinned);
    # "groups" = the release's protocol: combinations of each confounder's below-/above-train-range groups,
    # values drawn from the group at each reset (Pendulum: mass, length in {0.5, 0.7} or {1.3, 1.5} -> 4 settings)
    settings: str = "grid"  # one of domino.training.rollout.SETTING_MODES
    # evaluate after iterations every-1, 2·every-1, ... and the last (1 = after each). Nothing else depends on it:
    # the training, the collected data and the last iteration's numbers are the same for any value, so a run
    # directory accepts another value (``SCHEDULE_KEYS``); a record of an iteration not evaluated has no test_* /
    # train_return keys. For the cost: evaluation is about a third of a MuJoCo run's wall time at every = 1.
    every: int = 1

    def __post_init__(self) -> None:
        self.validate()

    def evaluates(self, iteration: int, iterations: int) -> bool:
        """Whether iteration ``iteration`` (0-based) of a run of ``iterations`` is evaluated."""
        return (iteration + 1) % self.every == 0 or iteration == iterations - 1

    def validate(self) -> "EvalConfig":
        if type(self.every) is not int or self.every < 1:
            raise ConfigError(f"eval.every must be an integer >= 1 (1 = evaluate after every iteration), got {self.every!r}")
        if self.episodes_per_setting < 1:
            raise ConfigError(f"eval.episodes_per_setting must be >= 1, got {self.episodes_per_setting}")
        if self.train_episodes < 0:
            raise ConfigError(f"eval.train_episodes must be >= 0, got {self.train_episodes}")
        if self.settings not in SETTING_MODES:
            raise ConfigError(f"eval.settings must be one of {', '.join(SETTING_MODES)}, got {self.settings!r}")
        if not _episode_length_ok(self.episode_length):
            raise ConfigError(f"eval.episode_length must be a positive integer, 'env' or 'reference', "
                              f"got {self.episode_length!r}")
        return self


@dataclass
class RunConfig:
    """Everything that defines a run; ``config.yaml`` in a run directory is this, resolved (:func:`to_dict`)."""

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
    model: ModelConfig | None = field(default_factory=ModelConfig)  # None for the reference agents (no model)


SECTIONS = ("collect", "planner", "eval", "model")
_SCALARS = tuple(f.name for f in dataclasses.fields(RunConfig) if f.name not in SECTIONS)


def _annotations(cls: type) -> dict[str, str]:
    return {f.name: str(f.type) for f in dataclasses.fields(cls)}


# every settable key of each section and its annotation; the planner's: the optimiser's, then the agent's
_KEYS: dict[str, dict[str, str]] = {
    "collect": _annotations(CollectConfig),
    "planner": {**_annotations(CEMConfig), **{k: v for k, v in _annotations(PlannerConfig).items() if k != "optimizer"}},
    "eval": _annotations(EvalConfig),
    "model": _annotations(ModelConfig),
}


def load_preset(name: str, directory: Path = PRESET_DIR, what: str = "preset",
                _chain: tuple[str, ...] = ()) -> dict[str, Any]:
    """A preset's dotted overrides (e.g. ``{"planner.horizon": 30}``) from ``directory/<name>.yaml``. A preset may
    compose: ``extends: <preset>`` takes that preset's values first, its own over them (``paper-model`` is
    ``learn`` with the paper's world model)."""
    name = canonical_preset(name, directory, what)  # case-insensitive, "did you mean" for a near miss
    path = Path(directory) / f"{name}.yaml"
    if name in _chain:
        raise ConfigError(f"{what} {name!r} extends itself: {' -> '.join((*_chain, name))}")
    data = yaml.safe_load(path.read_text()) or {}
    base = data.get("extends")
    values = {} if base is None else load_preset(str(base), directory, what, (*_chain, name))
    values.update(flatten({k: v for k, v in data.items() if k not in ("description", "extends")}))
    return values


def canonical_preset(name: str, directory: Path = PRESET_DIR, what: str = "preset") -> str:
    """The preset file's own name for ``name`` (``MUJOCO`` -> ``mujoco``); ConfigError with the valid names."""
    return closest(name, list_presets(directory), what)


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
    dotted key); a PlannerConfig's optimiser keys are the planner section's own (``planner.horizon``)."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            check_types(value, prefix if isinstance(obj, PlannerConfig) else f"{prefix}{f.name}.")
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
    if device not in DEVICES:
        raise ConfigError(f"{key} must be one of {', '.join(DEVICES)}, got {device!r}")
    if not torch.cuda.is_available():
        raise ConfigError(f"{key}={device!r} is not available on this machine (torch sees no CUDA GPU); use {key}=cpu")


def build_config(
    env: str,
    method: str,
    preset: str = "paper",
    seed: int = 0,
    overrides: Mapping[str, Any] | None = None,
) -> RunConfig:
    """Defaults (the appendix) <- preset <- ``--set`` overrides, parsed and validated once into a RunConfig.

    For the reference agents (``oracle``, ``random``) ``model.*`` values do not apply (there is no model)
    and are dropped, and ``iterations`` is 1: they are evaluated once, with the run's planner and protocol.
    """
    check_seed(seed)
    info = env_info(env)
    method = canonical_method(method)
    preset = canonical_preset(preset)
    values = {**load_preset(preset), **(overrides or {})}
    if is_baseline(method):
        values = {k: v for k, v in values.items() if not (k.startswith("model.") or k == "iterations")}
        values["iterations"] = 1
    scalars, sections = group(values, RUN_KEYS)
    cfg = _assemble({**scalars, "env": info.id, "method": method, "preset": preset, "seed": seed}, sections)
    check_device(cfg.device)
    return cfg


@dataclass(frozen=True)
class Keys:
    """The settable dotted keys of a config and their annotations: top-level ``scalars``, and ``sections`` of
    ``section.key``; ``what`` names the config in errors (``unknown PPO config key 'x'``)."""

    scalars: Mapping[str, str]
    sections: Mapping[str, Mapping[str, str]]
    what: str = "config"
    listed: tuple[str, ...] = ()  # the valid keys an unknown top-level key's error lists (default: the scalars)


def group(values: Mapping[str, Any], keys: Keys | None = None) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """Dotted keys (``{"planner.horizon": 20, "iterations": 3}``) -> (top-level values, values per section), each
    value checked against its field's annotation (``coerce``); ConfigError naming an unknown or malformed key.
    ``keys``: a RunConfig's by default (``RUN_KEYS``); PPO passes its own (the same override/coerce path)."""
    keys = keys if keys is not None else RUN_KEYS
    scalars: dict[str, Any] = {}
    sections: dict[str, dict[str, Any]] = {name: {} for name in keys.sections}
    for key, value in values.items():
        section, _, name = key.partition(".")
        if section in keys.sections and name and "." not in name:
            valid = keys.sections[section]
            if section == "model" and name not in valid:
                raise ConfigError(f"unknown model field(s) {name}; valid fields: {', '.join(sorted(valid))}")
            if name not in valid:
                raise ConfigError(f"unknown {keys.what} key {key!r}; valid {section} keys: {', '.join(sorted(valid))}")
            sections[section][name] = coerce(key, valid[name], value)
        elif section == "model" and "model" in keys.sections and not name:
            raise ConfigError("--set model needs a field, e.g. model.lr=1e-3")
        elif key in keys.scalars:
            scalars[key] = coerce(key, keys.scalars[key], value)
        else:
            where, valid = ((f"{section} keys", sorted(keys.sections[section])) if section in keys.sections and name
                            else ("keys", list(keys.listed or keys.scalars)))
            raise ConfigError(f"unknown {keys.what} key {key!r}; valid {where}: {', '.join(valid)}")
    return scalars, sections


RUN_KEYS = Keys({k: v for k, v in _annotations(RunConfig).items() if k in _SCALARS}, _KEYS,
                listed=tuple(f.name for f in dataclasses.fields(RunConfig)))


def _section(name: str, build: Any) -> Any:
    """``build()``, its ValueError a ConfigError naming the section's key (``planner.alpha must be ...``)."""
    try:
        return build()
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        msg = str(exc).splitlines()[0]
        if name == "planner" and not msg.startswith("planner."):
            msg = f"planner.{msg}"
        raise ConfigError(msg) from exc


def _planner(values: Mapping[str, Any]) -> PlannerConfig:
    """The flat planner section -> PlannerConfig (its optimiser's keys -> its CEMConfig), each validated once."""
    own = PlannerConfig.agent_fields()
    optimizer = _section("planner", lambda: CEMConfig(**{k: v for k, v in values.items() if k not in own}))
    return _section("planner", lambda: PlannerConfig(optimizer, **{k: v for k, v in values.items() if k in own}))


def _model(method: str, env: str, values: Mapping[str, Any]) -> ModelConfig | None:
    """The method's ModelConfig from its section's values (None for a reference agent, which has none); N
    (``num_contexts``) defaults to the env's number of confounders (reference-notes §1; appendix E.3 varies it)."""
    if is_baseline(method):
        if values:
            raise ConfigError(f"the {method!r} agent has no model, but the config has model values")
        return None
    values = dict(values)
    if "num_contexts" not in values:
        values["num_contexts"] = len(env_class(env).space.names)
    return _section("model", lambda: model_config(method, **values))


def _assemble(scalars: Mapping[str, Any], sections: Mapping[str, Mapping[str, Any]]) -> RunConfig:
    """A RunConfig from checked values: each section built (and so validated) once, then :func:`check_run`."""
    method = scalars.get("method", RunConfig.method)
    if method not in METHODS and not is_baseline(method):
        raise ConfigError(f"unknown method {method!r}; valid methods: {', '.join(METHODS)} "
                          f"(reference agents: {', '.join(BASELINE_AGENTS)})")
    cfg = RunConfig(
        **scalars,
        collect=CollectConfig(**sections.get("collect", {})),
        planner=_planner(sections.get("planner", {})),
        eval=EvalConfig(**sections.get("eval", {})),
        model=_model(method, scalars.get("env", RunConfig.env), sections.get("model", {})),
    )
    check_run(cfg)
    return cfg


def check_run(cfg: RunConfig) -> None:
    """The checks that span fields or sections, in one place (each section checks its own values)."""
    check_seed(cfg.seed)
    for key in ("iterations", "torch_threads"):
        if getattr(cfg, key) < 1:
            raise ConfigError(f"{key} must be >= 1, got {getattr(cfg, key)}")
    if cfg.device not in DEVICES:
        raise ConfigError(f"device must be one of {', '.join(DEVICES)}, got {cfg.device!r}")
    if is_baseline(cfg.method):
        if cfg.model is not None:
            raise ConfigError(f"the {cfg.method!r} agent has no model, but the config has model values")
        return
    if cfg.method not in METHODS:
        raise ConfigError(f"unknown method {cfg.method!r}; valid methods: {', '.join(METHODS)} "
                          f"(reference agents: {', '.join(BASELINE_AGENTS)})")
    if not isinstance(cfg.model, ModelConfig):
        raise ConfigError(f"model: expected the {cfg.method!r} model's values, got {cfg.model!r}")
    if cfg.model.method != cfg.method:
        raise ConfigError(f"model.method ({cfg.model.method!r}) must equal the run's method ({cfg.method!r})")
    # planner.particles as a multiple of model.ensemble_size is the MPC agent's check, at its construction (as it
    # always was): a config that only feeds the oracle agent or a report's budget comparison may have any value


def validate(cfg: RunConfig) -> None:
    """Every value of ``cfg`` (for a config changed after it was built): types (each naming its key), each
    section's own checks, then :func:`check_run`; ConfigError."""
    check_types(cfg)
    cfg.collect.validate()
    cfg.eval.validate()
    _section("planner", cfg.planner.validate)
    if cfg.model is not None:
        _section("model", cfg.model.validate)
    check_run(cfg)


# The release's episode lengths (reference-notes §1): 1000 steps, 500 for Hopper/CartPole/Pendulum.
REFERENCE_EPISODE_LENGTH = {"Hopper": 500, "CartPoleSwingUp": 500, "Pendulum": 500}


def episode_length(setting: int | str, env_id: str) -> int:
    """Resolve ``200`` / ``"env"`` / ``"reference"`` to a number of steps for ``env_id``."""
    info = env_info(env_id)
    if setting == "env":
        return info.max_episode_steps
    if setting == "reference":
        family = info.id.removeprefix("domino/").split("-")[0]
        return REFERENCE_EPISODE_LENGTH.get(family, 1000)
    return int(setting)


def to_dict(cfg: RunConfig) -> dict[str, Any]:
    """``config.yaml``'s mapping: the top-level values, then each section; ``planner`` flat (the optimiser's
    keys, then the agent's), ``model`` every ModelConfig value but ``method`` (tuples as lists; ``{}``: no model);
    ``eval.every`` only where it is not 1."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if f.name == "planner":
            out[f.name] = {**dataclasses.asdict(value.optimizer),
                           **{k: getattr(value, k) for k in PlannerConfig.agent_fields()}}
        elif f.name == "model":
            full = {} if value is None else dataclasses.asdict(value)
            out[f.name] = {k: list(v) if isinstance(v, tuple) else v for k, v in full.items() if k != "method"}
        elif dataclasses.is_dataclass(value):
            out[f.name] = dataclasses.asdict(value)
        else:
            out[f.name] = value
    if out["eval"]["every"] == 1:  # written only where set: a config.yaml of every = 1 is the one written before it existed
        del out["eval"]["every"]
    return out


def from_dict(data: Mapping[str, Any]) -> RunConfig:
    """Inverse of ``to_dict`` (for ``config.yaml``), the same trip as ``build_config``'s: every value checked
    against its annotation, each section built once; unknown keys are an error. A key missing from an older
    file takes its default (the planner's and model's as ``build_config`` resolves them)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"invalid config: expected a mapping, got {type(data).__name__}")
    unknown = [k for k in data if k not in _SCALARS and k not in SECTIONS]
    if unknown:
        raise ConfigError(f"invalid config: unknown key(s) {', '.join(map(str, unknown))}; valid keys: "
                          f"{', '.join(f.name for f in dataclasses.fields(RunConfig))}")
    flat: dict[str, Any] = {k: v for k, v in data.items() if k in _SCALARS}
    for name in SECTIONS:
        section = data.get(name) or {}
        if not isinstance(section, Mapping):
            raise ConfigError(f"invalid config: {name} must be a mapping, got {section!r}")
        flat.update({f"{name}.{k}": v for k, v in section.items()})
    scalars, sections = group(flat, RUN_KEYS)
    return _assemble(scalars, sections)


# The keys (section, name) that only schedule a run's evaluation: the training and the last iteration's numbers do
# not depend on them, so a run directory, ``domino train --out`` and ``domino sweep`` accept another value.
SCHEDULE_KEYS: tuple[tuple[str, str], ...] = (("eval", "every"),)


def _unscheduled(d: Mapping[str, Any]) -> dict[str, Any]:
    """A config dict (``to_dict``) with every ``SCHEDULE_KEYS`` entry set to None."""
    out = dict(d)
    for section, name in SCHEDULE_KEYS:
        out[section] = {**(out.get(section) or {}), name: None}
    return out


def run_identity(d: Mapping[str, Any]) -> dict[str, Any]:
    """A config dict (``to_dict``) without what a run directory may change from one call to the next:
    ``iterations`` (a run is extended) and the ``SCHEDULE_KEYS``."""
    return _unscheduled({**d, "iterations": None})


def same_run(a: RunConfig, b: RunConfig) -> bool:
    """Whether two run configs are the same experiment bar the preset's name and the ``SCHEDULE_KEYS`` (the same
    training, the same last iteration)."""
    return _unscheduled({**to_dict(a), "preset": ""}) == _unscheduled({**to_dict(b), "preset": ""})


def preset_of(cfg: RunConfig) -> str | None:
    """The preset at which a plain run (no ``--set``) of ``cfg``'s env, method and seed is ``cfg``: its own preset
    if that holds, else the first in name order, None if none does. A sweep variant that a later preset names
    (``paper-model`` + ``model.max_batches_per_epoch=0`` is ``mujoco``) is that preset's plain run."""
    for name in sorted(list_presets(), key=lambda n: n != cfg.preset):
        try:
            plain = build_config(cfg.env, cfg.method, name, cfg.seed)
        except ConfigError:  # e.g. a preset that this method or env does not admit
            continue
        if same_run(plain, cfg):
            return name
    return None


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
