"""`domino sweep`: every (env, method, seed) as a Ray Tune trial that trains (or evaluates) one run directory.

Each trial is an ordinary run directory ``<out>/<env alias>/<method>-<preset>-s<seed>``, exactly what
``domino train`` / ``domino baseline`` would write; Ray only schedules them. Run directories resume
themselves from ``checkpoint.pt``, so a trial Ray retries after a failure, or one restarted by running the
same sweep again after an interrupt, continues from its last completed iteration; finished trials are
skipped before Ray starts. Ray's own bookkeeping goes to ``<out>/_ray`` (experiment state, per-trial
``result.json``) and each trial's log to ``<out>/_ray/logs/``.

PPO trials (``domino train-ppo``, Algorithm 2) are methods too: ``ppo`` (plain PPO) and ``ppo+<method>``
(PPO on the frozen encoder of a model-based run), run directories ``<out>/<alias>/ppo[+<method>]-<ppo
preset>-s<seed>`` with the PPO preset ``ppo_preset`` and the PPO overrides ``ppo_set`` (``set`` is the
model-based one). The encoder of ``ppo+domino`` at seed s is the run directory
``<encoder_root>/<alias>/domino-<encoder_preset>-s<encoder_seed>`` (defaults: the sweep's ``out``, its
``preset`` and s): when that is a trial of the same sweep the PPO trial runs after it, in a second round of
trials; otherwise it must be a finished run directory already, else the sweep stops before Ray starts.

By default an embedded local Ray sized to this machine runs the trials (trials x ``torch_threads`` <=
cores); ``address`` connects to an existing cluster instead (its nodes must have ``domino`` installed and
see ``out`` at the same path, e.g. a shared filesystem).
"""

from __future__ import annotations

import os
import re
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from domino import config as C


class SweepError(RuntimeError):
    """One or more trials failed after every retry."""


class SweepInterrupted(SweepError):
    """The sweep was stopped (Ctrl-C) with trials unfinished; running it again resumes them."""


class RayConnectionError(ValueError):
    """The Ray cluster given by ``--address`` cannot be reached (a user error: one line, exit 2)."""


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


VARIANT_FILE = "variant.yaml"
_VARIANT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
PPO = "ppo"


def ppo_method(name: str) -> tuple[str, str | None] | None:
    """A PPO method name: ``"ppo"`` -> ("ppo", None), ``"ppo+DOMINO"`` -> ("ppo+domino", "domino"); None for any
    other name. ConfigError when the part after ``ppo+`` is no method with a context."""
    key = str(name).strip().lower()
    if key == PPO:
        return PPO, None
    if not key.startswith(PPO + "+"):
        return None
    enc = key[len(PPO) + 1:]
    from domino.methods import METHODS, model_config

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


# ----------------------------------------------------------------------------------------------
# input
# ----------------------------------------------------------------------------------------------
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
    import yaml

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
    from domino.methods import METHODS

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


def _yaml_scalar(value: Any) -> str:
    import yaml

    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def default_ppo_preset(preset: str) -> str:
    """The PPO preset of a sweep whose (model-based) preset is ``preset``: the PPO preset of the same name where
    there is one (paper, fast, smoke), else fast."""
    from domino.training.ppo import list_ppo_presets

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
    from domino.envs import env_info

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
                name = f"{alias}/{base}-{cfg.preset}-s{cfg.seed}"
                if name in seen:  # e.g. "DOMINO" and "domino"
                    continue
                seen.add(name)
                if cfg.method == "oracle":
                    from domino.planning.oracle import NoTrueDynamicsError, has_true_dynamics

                    if not has_true_dynamics(cfg.env):
                        raise NoTrueDynamicsError(f"{cfg.env} has no true-dynamics model for the oracle agent")
                trial = Trial(name, cfg, out / alias / f"{base}-{cfg.preset}-s{cfg.seed}", variant)
                _check_run_dir(trial)
                trials.append(trial)
    return trials


def _ppo_trial(env: str, alias: str, ppo: tuple[str, str | None], variant: Variant | None, seed: int,
               ppo_preset: str, overrides: Mapping[str, Any], out: Path, encoder: Path) -> Trial:
    """A PPO trial; for ``ppo+<method>`` its config names the encoder run but holds no encoder weights yet
    (``resolve_ppo`` loads them when the encoder run is finished)."""
    from domino.training.ppo import build_ppo_config

    cfg = build_ppo_config(env, ppo_preset, seed, overrides)
    method, enc_method = ppo
    if enc_method is not None:
        cfg.method, cfg.encoder, cfg.encoder_method = method, str(encoder.resolve()), enc_method
    base = variant.name if variant is not None else method
    run_dir = out / alias / f"{base}-{cfg.preset}-s{cfg.seed}"
    return Trial(f"{alias}/{base}-{cfg.preset}-s{cfg.seed}", cfg, run_dir, variant,
                 encoder if enc_method is not None else None)


def resolve_ppo(trial: Trial):
    """The full PPOConfig of a PPO trial: for ``ppo+<method>``, with the (finished) encoder run's config and last
    iteration, as ``domino train-ppo --encoder`` writes it; the run directory is checked against it (RunDirError:
    another config, or an unusable encoder run: another env, no context, ...)."""
    import copy

    from domino.runs import RunDirError
    from domino.training.ppo import load_encoder, validate_ppo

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


def _differing(saved: Mapping[str, Any], wanted: Mapping[str, Any]) -> list[str]:
    """The keys whose values differ between a run directory's saved config and the trial's (sorted)."""
    return [k for k in sorted(set(saved) | set(wanted)) if saved.get(k) != wanted.get(k)]


def _check_ppo_run_dir(trial: Trial, cfg=None) -> None:
    """A PPO trial's existing run directory must hold the same PPO config (``total_steps`` may differ: extend);
    without ``cfg`` (the encoder not loaded yet) the encoder's config and iteration are not compared."""
    from domino.runs import CONFIG, RunDirError
    from domino.training.ppo import load_ppo_config, ppo_to_dict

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
    """Refuse, before Ray starts, a run directory made with another config (``iterations`` may differ: extend)."""
    from domino.runs import CONFIG, RunDirError, load_run_config

    if trial.ppo:
        return _check_ppo_run_dir(trial)
    if not (trial.run_dir / CONFIG).exists():
        return
    saved = {**C.to_dict(load_run_config(trial.run_dir)), "iterations": None}
    wanted = {**C.to_dict(trial.cfg), "iterations": None}
    keys = _differing(saved, wanted)
    if keys:
        raise RunDirError(f"run directory {str(trial.run_dir)!r} was made with another config "
                          f"(differs in: {', '.join(keys)}); use another --out or the same --preset/--set")


def is_complete(trial: Trial) -> bool:
    """Whether the trial's run directory holds every iteration (one line for a baseline; a PPO run: every
    evaluation, ``PPOConfig.iterations``)."""
    from domino.runs import read_metrics

    return len(read_metrics(trial.run_dir)) >= trial.cfg.iterations


def schedule(trials: list[Trial], pending: list[Trial]) -> tuple[list[Trial], list[Trial]]:
    """The two rounds of a sweep's pending trials: ``ppo+<method>`` trials whose encoder run is a pending trial of
    the same sweep go second (after it); all others first. Raises ConfigError, before Ray starts, for a
    ``ppo+<method>`` trial whose encoder run is no trial of the sweep and is missing or unfinished."""
    from domino.runs import CONFIG, load_run_config, read_metrics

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


# ----------------------------------------------------------------------------------------------
# Ray
# ----------------------------------------------------------------------------------------------
def _quiet_ray_env() -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # with verbose=0 the legacy reporter prints nothing
    os.environ.setdefault("TUNE_PRINT_ALL_TRIAL_ERRORS", "0")  # our callback prints one line; the traceback is in error.txt
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "1000")


def _check_reachable(address: str, timeout: float = 3.0) -> None:
    """Fail in seconds, not minutes (Ray retries an unreachable GCS for ~10 min), for ``host:port`` addresses."""
    if address in ("auto", "local"):
        return
    host_port = address.split("://", 1)[-1].rstrip("/")
    host, sep, port = host_port.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RayConnectionError(f"cannot reach Ray cluster at {address!r}: expected HOST:PORT (e.g. 10.0.0.5:6379), "
                                 f"ray://HOST:PORT or auto")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout) as conn:
            speaks_grpc = _answers_http2(conn, timeout)
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise RayConnectionError(f"cannot reach Ray cluster at {address}: {reason}") from None
    if not speaks_grpc:
        raise RayConnectionError(f"cannot reach Ray cluster at {address}: the port accepts TCP connections but gave no "
                                 f"gRPC (HTTP/2) answer within {timeout:g} s, so it is no Ray GCS or Ray client server")


_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"  # + empty SETTINGS


def _answers_http2(conn: socket.socket, timeout: float) -> bool:
    """Whether the server on ``conn`` speaks HTTP/2, as every gRPC server (Ray's GCS and client server) does: its
    first frame after the client preface is a SETTINGS frame (type 0x4 at byte 3 of the 9-byte frame header)."""
    conn.settimeout(timeout)
    try:
        conn.sendall(_HTTP2_PREFACE)
        head = b""
        deadline = time.monotonic() + timeout
        while len(head) < 9 and time.monotonic() < deadline:
            chunk = conn.recv(9 - len(head))
            if not chunk:
                break
            head += chunk
    except OSError:
        return False
    return len(head) == 9 and head[3] == 0x04


def _cores() -> int:
    """CPU cores this process may use (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def start_ray(address: str | None, num_cpus: int | None = None) -> bool:
    """Connect to ``address`` or start an embedded local Ray (``num_cpus`` default: this machine's cores);
    True when this call started it (then the caller shuts it down)."""
    import logging

    _quiet_ray_env()
    import ray

    if ray.is_initialized():
        return False
    common = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
                  configure_logging=True)
    if address:
        _check_reachable(address)
        # A port that accepts TCP but is no Ray GCS: give up after ~5 connection attempts, not 20, quietly.
        os.environ.setdefault("RAY_gcs_server_port_wait_time_s", "5")
        try:
            ray.init(address=address, **common)
        except (ConnectionError, RuntimeError, TimeoutError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise RayConnectionError(f"cannot reach Ray cluster at {address}: {first}") from None
        return True
    ray.init(address="local", num_cpus=num_cpus or _cores(), **common)
    return True


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[-1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: fall back to a signal probe
        try:
            os.kill(pid, 0)
            return True
        except ProcessLookupError:
            return False
        except PermissionError:
            return True


def _exit_with_driver(driver_pid: int | None, interval: float = 0.5) -> None:
    """End this trial process when the sweep that started it is gone.

    Killing a sweep (SIGKILL of its process group) leaves Ray's worker processes, which sit in process groups
    of their own, running for a while; a trial that kept training its run directory would race the same
    directory in the restarted sweep. The worker's parent is the raylet: when it changes (the raylet died) or,
    for an embedded Ray, when the driver process has died, exit at once; the run directory resumes later.
    """
    import threading

    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(interval)
            if os.getppid() != parent or (driver_pid is not None and not _alive(driver_pid)):
                os._exit(1)

    threading.Thread(target=watch, name="domino-sweep-watchdog", daemon=True).start()


def _run_trial(config: dict, specs: dict) -> None:
    """The Tune trainable: train (or evaluate) one run directory, then report its last metrics line."""
    from ray import tune

    spec = specs[config["trial"]]
    _exit_with_driver(spec.get("driver_pid"))
    if spec.get("kind") == "ppo":
        from domino.training.ppo import ppo_from_dict

        cfg = ppo_from_dict(spec["cfg"])
    else:
        cfg = C.from_dict(spec["cfg"])
    threads = str(cfg.torch_threads)
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = threads
    import torch

    torch.set_num_threads(cfg.torch_threads)
    log_path = Path(spec["log"])
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("a", buffering=1) as fh:
        def log(msg: str) -> None:
            fh.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}\n")

        log(f"trial {config['trial']} on pid {os.getpid()} ({threads} torch thread(s))")
        if spec.get("kind") == "ppo":
            from domino.training.ppo import train_ppo

            records = train_ppo(cfg, spec["run_dir"], progress=False, log=log)
        elif C.is_baseline(cfg.method):
            from domino.experiments.baseline import run_baseline

            records = run_baseline(cfg, spec["run_dir"], progress=False, log=log)
        else:
            from domino.training.loop import train

            records = train(cfg, spec["run_dir"], progress=False, log=log)
        last = records[-1]
        log(f"done: iteration {last['iteration']}, test_return {last['test_return']}")
    tune.report({"iteration_done": last["iteration"], "test_return": last["test_return"],
                 "train_return": last["train_return"], "run_dir": spec["run_dir"]})


def _callback(log: Callable[[str], None], total: int):
    """A Tune callback that logs trial starts, retries, completions and failures on the driver."""
    from ray.tune import Callback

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
            import yaml

            from domino.utils import atomic_write_text

            t.run_dir.mkdir(parents=True, exist_ok=True)
            atomic_write_text(t.run_dir / VARIANT_FILE, yaml.safe_dump(t.variant.as_dict(), sort_keys=False))
    finished = len(trials) - len(pending)
    ppo_presets = sorted({t.cfg.preset for t in trials if t.ppo})
    log(f"sweep: {len(trials)} trial{'s' if len(trials) != 1 else ''} ({', '.join(sorted({t.name.split('/')[0] for t in trials}))} x "
        f"{', '.join(dict.fromkeys(t.variant.name if t.variant else t.cfg.method for t in trials))} x seeds "
        f"{','.join(str(s) for s in dict.fromkeys(t.cfg.seed for t in trials))}, preset {preset!r}"
        + (f", PPO preset {', '.join(map(repr, ppo_presets))}" if ppo_presets else "") + f") under {out}")
    if finished:
        log(f"skipping {finished} finished trial{'s' if finished != 1 else ''}")
    if not pending:
        return [t.run_dir for t in trials]
    resumed = sum((t.run_dir / "checkpoint.pt").exists() for t in pending)
    if resumed:
        log(f"resuming {resumed} unfinished trial{'s' if resumed != 1 else ''} from "
            f"{'their checkpoints' if resumed != 1 else 'its checkpoint'}")
    if second:
        log(f"then {len(second)} PPO trial{'s' if len(second) != 1 else ''} after the encoder run{'s' if len(second) != 1 else ''} "
            f"this sweep trains: {', '.join(t.name for t in second)}")

    t_ray = time.perf_counter()
    started = start_ray(address)
    errors: list = []
    not_started: list[str] = []
    interrupted = False
    try:
        import ray

        cluster_cpus = int(ray.cluster_resources().get("CPU", cores))
        slots = max(1, cluster_cpus // threads)
        where = f"Ray cluster at {address}" if address else "an embedded local Ray"
        ready_s = time.perf_counter() - t_ray
        rounds = [first, second]
        for i, round_ in enumerate(rounds):
            if i == 1:  # the PPO trials whose encoders the first round trained
                if interrupted:
                    break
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
                round_ = ready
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
            import ray

            ray.shutdown()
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
    return [t.run_dir for t in trials]


def _fit(trials: list[Trial], cfgs: Mapping[str, Any], out: Path, address: str | None, threads: int, concurrent: int,
         max_failures: int, log: Callable[[str], None], suffix: str = "") -> tuple[list, bool]:
    """One Tune run over ``trials`` (Ray already started): (the results with errors, whether it was interrupted).
    ``cfgs``: the resolved PPOConfig of each PPO trial (``resolve_ppo``)."""
    import logging

    from ray import tune

    def spec(t: Trial) -> dict:
        if t.ppo:
            from domino.training.ppo import ppo_to_dict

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
