"""The input of ``domino sweep``: seeds, names, the sweep config file (YAML) and its ``variants:``, and PPO
method names (``ppo``, ``ppo+<method>``)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from domino import config as C
from domino.methods import METHODS, model_config

VARIANT_FILE = "variant.yaml"
_VARIANT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
PPO = "ppo"


@dataclass(frozen=True)
class Variant:
    """A named method configuration of a sweep config's ``variants:`` list: ``method`` with extra ``set``
    overrides (over the sweep's own ``set``), its own run directories ``<alias>/<name>-<preset>-s<seed>`` and
    its own row in ``domino report`` (the name is written to ``RUN_DIR/variant.yaml``, which the report reads)."""

    name: str
    method: str
    overrides: tuple  # sorted (dotted key, value) pairs

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "method": self.method, "set": dict(self.overrides)}


def ppo_method(name: str) -> tuple[str, str | None] | None:
    """A PPO method name: ``"ppo"`` -> ("ppo", None), ``"ppo+DOMINO"`` -> ("ppo+domino", "domino"); None for any
    other name. ConfigError when the part after ``ppo+`` is no method with a context."""
    key = str(name).strip().lower()
    if key == PPO:
        return PPO, None
    if not key.startswith(PPO + "+"):
        return None
    enc = key[len(PPO) + 1:]
    with_context = [m for m in METHODS if model_config(m).uses_context]
    try:
        enc = C.canonical_method(enc)
    except C.ConfigError:
        raise C.ConfigError(f"unknown method {name!r}: after 'ppo+' comes the method of the encoder run, one of "
                            f"{', '.join(with_context)}") from None
    if enc not in with_context:
        raise C.ConfigError(f"method {name!r}: {enc!r} has no context encoder for PPO to read; use ppo (plain PPO) "
                            f"or ppo+METHOD with METHOD one of {', '.join(with_context)}")
    return f"{PPO}+{enc}", enc


def parse_seeds(spec: str | int | Iterable[int | str]) -> list[int]:
    """``"0-4"`` -> [0, 1, 2, 3, 4]; ``"0,2,5"``, ``"0-2,7"``, ``3`` and lists of those work too."""
    items: list[Any]
    if isinstance(spec, bool):
        raise C.ConfigError(f"invalid seeds {spec!r}; expected e.g. 0-4 or 0,2,5")
    if isinstance(spec, int):
        items = [spec]
    elif isinstance(spec, str):
        items = [part.strip() for part in spec.split(",")]
    else:
        items = list(spec)
    seeds: list[int] = []
    for item in items:
        text = str(item).strip()
        try:
            if isinstance(item, int) and not isinstance(item, bool):
                values = [item]
            elif "-" in text[1:]:
                lo, hi = (int(x) for x in text.split("-", 1))
                if hi < lo:
                    raise ValueError
                values = list(range(lo, hi + 1))
            else:
                values = [int(text)]
        except ValueError:
            raise C.ConfigError(f"invalid seeds {spec!r}; expected e.g. 0-4 or 0,2,5") from None
        for value in values:
            if value < 0:
                raise C.ConfigError(f"invalid seed {value} in {spec!r}; seeds are >= 0")
            if value not in seeds:
                seeds.append(value)
    if not seeds:
        raise C.ConfigError(f"no seeds in {spec!r}; expected e.g. 0-4 or 0,2,5")
    return seeds


def _names(value: str | Iterable[str], what: str) -> list[str]:
    """``"a,b"`` or ``["a", "b"]`` -> ["a", "b"] (order kept, duplicates dropped)."""
    items = value.split(",") if isinstance(value, str) else [str(v) for v in value]
    out: list[str] = []
    for item in (i.strip() for i in items):
        if item and item not in out:
            out.append(item)
    if not out:
        raise C.ConfigError(f"no {what} given")
    return out


def load_sweep_file(path: str | Path) -> dict[str, Any]:
    """A sweep config (YAML): ``envs``, ``methods``, ``seeds``, optional ``preset``, ``set``, ``out``,
    ``max_concurrent``, ``max_failures``; ``set`` is a list of ``key=value`` or a mapping.

    PPO trials (methods ``ppo``, ``ppo+<method>``): ``ppo_preset`` (a PPO preset: paper, fast, smoke; default:
    ``preset`` where that is a PPO preset's name too, else fast), ``ppo_set`` (PPO overrides, like ``set``),
    ``encoder_preset`` / ``encoder_seed`` / ``encoder_root`` (where a ``ppo+<method>`` trial's encoder run is:
    ``<encoder_root>/<alias>/<method>-<encoder_preset>-s<encoder_seed>``; defaults ``preset``, the trial's seed
    and ``out``).

    ``variants`` (optional): a list of ``{name, method, set}``, each a method with its own extra overrides, run
    like a method (every env x seed, run directories ``<alias>/<name>-<preset>-s<seed>``, a row of its own in
    ``domino report``). They are appended to the returned ``methods`` as ``Variant`` objects (``plan_trials``
    and ``run_sweep`` take them there), so a ``--methods`` option replaces both."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"sweep config {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise C.ConfigError(f"corrupt sweep config {path}: {str(exc).splitlines()[0]}") from exc
    if not isinstance(data, dict):
        raise C.ConfigError(f"sweep config {path} must be a mapping (envs, methods, seeds, ...)")
    valid = {"description", "envs", "methods", "variants", "seeds", "preset", "set", "out", "max_concurrent",
             "max_failures", "ppo_preset", "ppo_set", "encoder_preset", "encoder_seed", "encoder_root"}
    unknown = sorted(set(data) - valid)
    if unknown:
        raise C.ConfigError(f"unknown key(s) in sweep config {path}: {', '.join(unknown)}; valid: {', '.join(sorted(valid))}")
    for key in ("envs", "methods"):  # a comma-separated string or a list of names
        value = data.get(key)
        if value is not None and not (isinstance(value, str) or (isinstance(value, list) and all(isinstance(v, str) for v in value))):
            raise C.ConfigError(f"{key} in sweep config {path}: expected a list of names or a comma-separated string, "
                                f"got {value!r}")
    seeds = data.get("seeds")
    if seeds is not None and not (isinstance(seeds, (int, str)) and not isinstance(seeds, bool) or (
            isinstance(seeds, list) and all(isinstance(v, (int, str)) and not isinstance(v, bool) for v in seeds))):
        raise C.ConfigError(f"seeds in sweep config {path}: expected e.g. 0-4, 0,2,5, 3 or a list of those, got {seeds!r}")
    if "out" in data and not isinstance(data["out"], str):
        raise C.ConfigError(f"out in sweep config {path}: expected a directory path, got {data['out']!r}")
    overrides = data.get("set") or {}
    if isinstance(overrides, Mapping):  # nested or dotted keys, values typed by YAML
        overrides = C.parse_overrides([f"{k}={_yaml_scalar(v)}" for k, v in C.flatten(overrides).items()])
    elif isinstance(overrides, list):
        overrides = C.parse_overrides([str(x) for x in overrides])
    else:
        raise C.ConfigError(f"'set' in sweep config {path} must be a list of key=value or a mapping")
    data["set"] = overrides
    data["ppo_set"] = _parse_overrides(data.get("ppo_set") or {}, f"sweep config {path} (ppo_set)")
    variants = _parse_variants(data.get("variants"), path)
    if variants:  # they travel with the methods (a --methods option given on the command line replaces both)
        methods = data.get("methods") or []
        data["methods"] = (_names(methods, "methods") if methods else []) + variants
    data["variants"] = variants
    for key in ("max_concurrent", "max_failures", "encoder_seed"):
        value = data.get(key)
        if value is not None and (not isinstance(value, int) or isinstance(value, bool)):
            raise C.ConfigError(f"{key} in sweep config {path} must be an integer, got {value!r}")
    for key in ("preset", "ppo_preset", "encoder_preset", "encoder_root"):
        if key in data and not isinstance(data[key], str):
            raise C.ConfigError(f"{key} in sweep config {path} must be a {'path' if key == 'encoder_root' else 'name'}, "
                                f"got {data[key]!r}")
    return data


def _parse_overrides(value: Any, where: str) -> dict[str, Any]:
    if isinstance(value, Mapping):  # nested or dotted keys, values typed by YAML
        return C.parse_overrides([f"{k}={_yaml_scalar(v)}" for k, v in C.flatten(value).items()])
    if isinstance(value, list):
        return C.parse_overrides([str(x) for x in value])
    raise C.ConfigError(f"'set' in {where} must be a list of key=value or a mapping")


def _parse_variants(value: Any, path: Path) -> list[Variant]:
    """The ``variants:`` list of a sweep config: mappings {name, method, set}, names unique and no method's name."""
    if value is None:
        return []
    if not isinstance(value, list):
        raise C.ConfigError(f"'variants' in sweep config {path} must be a list of {{name, method, set}} mappings")
    out: list[Variant] = []
    for i, item in enumerate(value):
        where = f"variant {i + 1} of sweep config {path}"
        if not isinstance(item, Mapping) or not {"name", "method"} <= set(item) or set(item) - {"name", "method", "set"}:
            raise C.ConfigError(f"{where} must be a mapping with keys name, method and optionally set, got {item!r}")
        name = str(item["name"])
        if not _VARIANT_NAME.match(name):
            raise C.ConfigError(f"{where}: name {name!r} must be letters, digits, '_', '.', '+' or '-'")
        if name.lower() in {m.lower() for m in (*METHODS, *C.BASELINE_AGENTS, PPO, *(f"{PPO}+{m}" for m in METHODS))}:
            raise C.ConfigError(f"{where}: name {name!r} is a method's name; give the variant its own name")
        if any(v.name == name for v in out):
            raise C.ConfigError(f"{where}: name {name!r} is used twice")
        ppo = ppo_method(str(item["method"]))  # a PPO variant: its `set` holds PPO keys
        method = ppo[0] if ppo else C.canonical_method(str(item["method"]))
        sets = _parse_overrides(item.get("set") or {}, where)
        out.append(Variant(name, method, tuple(sorted(sets.items()))))
    return out


def _yaml_scalar(value: Any) -> str:
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()
