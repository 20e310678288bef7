"""The run-directory contract of ``domino train``, ``domino baseline`` and ``domino train-ppo``, in one place.

A run directory holds ``config.yaml`` (the resolved config), ``metrics.jsonl`` (one JSON line per completed
iteration, iterations 0, 1, ... in order), ``checkpoint.pt`` (the state after the last completed iteration),
``buffer/`` (one ``episode_NNNNNN.npz`` per collected episode) and ``tb/`` (TensorBoard events). The rules:

* **One writer.** A command that writes a run directory holds an exclusive ``fcntl.flock`` on
  ``RUN_DIR/.lock`` (the file holds the holder's pid) while it writes; a second writer gets
  ``RunDirError: run directory X is in use by process PID``. The lock dies with its process, so a killed
  run's directory is free again at once; the file is removed when the holder finishes.
* **Strict metrics.** Every line of ``metrics.jsonl`` must be a JSON object whose ``iteration`` is its
  0-based line number; anything else is a ``RunDirError`` naming the file and 1-based line. The one
  exception is a torn *last* line without a trailing newline (what a kill in the middle of an append
  leaves): readers ignore it and a resume drops it. No command deletes a valid line.
* **Resume or refuse.** A resume continues after the checkpoint's iteration. Metrics lines without a
  checkpoint are refused (``--restart`` deletes buffer, metrics, checkpoint and TensorBoard events and
  starts over), except a directory whose metrics already hold every iteration of its config (a committed
  results tree keeps only ``config.yaml`` and ``metrics.jsonl``): it is complete.
* **config.yaml describes work that was done.** A fresh run writes it before its first iteration; an
  extend (more iterations) rewrites it only after the first new iteration completed.

The CLI imports this module at startup (``domino --help`` stays free of torch): torch, ``domino.config`` and
``domino.utils`` (which imports torch) are imported inside the functions that need them.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
import yaml

CONFIG, METRICS, CHECKPOINT, BUFFER, TB, LOCK = "config.yaml", "metrics.jsonl", "checkpoint.pt", "buffer", "tb", ".lock"
PEER_STATE = "peer-state.pt"  # benchmarks/peer_pets.py's checkpoint (not a small output: `domino collect` skips it)
VISUALIZE = "visualize"  # `domino visualize RUN`'s default output folder, inside the run (visualize.json, .md, PNGs)
VISUALIZE_JSON, VISUALIZE_MD = f"{VISUALIZE}/visualize.json", f"{VISUALIZE}/visualize.md"


class RunDirError(RuntimeError):
    """A run directory that is missing, corrupt, in use, or was made with another config."""


def derive_seed(*parts: int) -> int:
    """A 31-bit seed derived from (run seed, iteration, purpose, ...), stable across resumes."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0] & 0x7FFFFFFF)


_seed = derive_seed  # the name the loops use


# ----------------------------------------------------------------------------------------------
# user paths
# ----------------------------------------------------------------------------------------------
def check_out_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """``path`` as a directory a command may write into (it exists as a directory, or can be created): a
    RunDirError naming ``flag`` and the path otherwise (empty, a file, a path under a file, a name too long,
    not writable). Writability is probed (a temporary file or directory, removed at once); nothing stays."""
    text = str(path)
    if not text.strip():
        raise RunDirError(f"{flag} is empty; give a directory")
    p = Path(path)
    try:
        absolute = p.absolute()
        if len(os.fsencode(str(absolute))) >= 4096:
            raise RunDirError(f"{flag} {text!r}: the path is longer than 4095 bytes")
        if p.exists():
            if not p.is_dir():
                raise RunDirError(f"{flag} {text!r} is not a directory ({'a file' if p.is_file() else 'a special file'})")
            try:
                fd, probe = tempfile.mkstemp(dir=p, prefix=".domino-probe-")
                os.close(fd)
                os.unlink(probe)
            except OSError as exc:
                raise RunDirError(f"{flag} {text!r} is not writable: {exc.strerror or exc}") from None
            return p
        parent = absolute
        while not parent.exists():
            parent = parent.parent
        if not parent.is_dir():
            raise RunDirError(f"{flag} {text!r}: {str(parent)!r} is a file, not a directory")
        try:
            name_max = os.pathconf(parent, "PC_NAME_MAX")
        except (OSError, ValueError):
            name_max = 255
        missing = absolute.relative_to(parent).parts
        for part in missing:
            if len(os.fsencode(part)) > name_max:
                raise RunDirError(f"{flag} {text!r}: the name {part[:16]!r}... is longer than {name_max} bytes")
        probe = parent / missing[0]
        try:
            os.mkdir(probe)
            os.rmdir(probe)
        except OSError as exc:
            raise RunDirError(f"{flag} {text!r}: cannot create it in {str(parent)!r}: {exc.strerror or exc}") from None
    except OSError as exc:
        raise RunDirError(f"{flag} {text!r}: {exc.strerror or exc}") from exc
    return p


def make_dir(path: Path, flag: str = "--out") -> None:
    """``mkdir -p`` with any OSError as a RunDirError naming the path."""
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"{flag} {str(path)!r}: cannot create it: {exc.strerror or exc}") from exc


# ----------------------------------------------------------------------------------------------
# the lock
# ----------------------------------------------------------------------------------------------
_HELD: dict[str, list] = {}  # realpath of a run directory -> [fd, depth] (re-entrant within a process)


def _holder(fd: int) -> str:
    for _ in range(20):  # the holder writes its pid right after taking the lock
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 64).decode(errors="replace").strip()
        if text:
            return text
        time.sleep(0.01)
    return "unknown"


def writer_pid(run_dir: str | os.PathLike) -> int | None:
    """The pid of the process writing ``run_dir`` (its lock file's pid, if that process is alive), else None. Reads
    only: never takes the lock, so it cannot make a starting writer fail. A killed writer leaves its lock file
    behind with a dead pid: None."""
    try:
        pid = int((Path(run_dir) / LOCK).read_text().strip() or "0")
    except (OSError, ValueError):
        return None
    if pid <= 0:
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:  # alive, another user's
        pass
    return pid


def run_name(alias: str, name: str, preset: str, seed: int) -> str:
    """The default run directory name under a root, ``<env alias>/<method or variant>-<preset>-s<seed>`` (what
    ``domino train``/``baseline``/``train-ppo`` use under ``runs/``, ``domino sweep`` and ``domino demo``)."""
    return f"{alias}/{name}-{preset}-s{seed}"


@contextmanager
def writing(run_dir: str | os.PathLike) -> Iterator[Path]:
    """The one way a command writes a run directory: ``--out`` checked (``check_out_dir``), made, locked for the
    block (``locked``); a directory this call created and left empty (the work was refused) is removed again."""
    path = check_out_dir(run_dir)
    fresh = not path.exists()
    make_dir(path)
    try:
        with locked(path):
            yield path
    finally:
        if fresh and path.is_dir() and not any(path.iterdir()):
            path.rmdir()  # refused before anything was written: leave nothing behind


@contextmanager
def locked(run_dir: str | os.PathLike) -> Iterator[None]:
    """Hold the exclusive lock of ``run_dir`` (which must exist) for the block; RunDirError if another process
    holds it. Re-entrant within one process."""
    run_dir = Path(run_dir)
    key = os.path.realpath(run_dir)
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield
        finally:
            _HELD[key][1] -= 1
        return
    path = run_dir / LOCK
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise RunDirError(f"cannot lock run directory {str(run_dir)!r}: {exc.strerror or exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise RunDirError(f"cannot lock run directory {str(run_dir)!r}: {exc.strerror or exc}") from exc
            pid = _holder(fd)
            os.close(fd)
            raise RunDirError(f"run directory {str(run_dir)!r} is in use by process {pid} (another domino command is "
                              f"writing it); wait for it to finish, or stop it and rerun") from None
        try:  # the file may have been removed by a holder that finished between our open and flock: retry
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _HELD[key] = [fd, 1]
    try:
        yield
    finally:
        del _HELD[key]
        try:
            path.unlink()  # while still holding it: a waiter that opened the old file retries on the inode check
        except OSError:
            pass
        os.close(fd)


# ----------------------------------------------------------------------------------------------
# metrics.jsonl
# ----------------------------------------------------------------------------------------------
@dataclass
class MetricsFile:
    """``metrics.jsonl`` as read: its whole records, and what a resume must repair."""

    path: Path
    records: list[dict] = field(default_factory=list)
    valid_bytes: int = 0  # length of the prefix holding ``records`` (each line with its newline)
    size: int = 0  # the file's length (0: missing or empty)
    torn: bool = False  # a torn last line (no newline, not a record) follows the records
    unterminated: bool = False  # the last record has no trailing newline


def scan_metrics(run_dir: str | os.PathLike) -> MetricsFile:
    """Read ``run_dir/metrics.jsonl`` strictly (see the module docstring); RunDirError naming file and line."""
    path = Path(run_dir) / METRICS
    out = MetricsFile(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return out
    except OSError as exc:
        raise RunDirError(f"cannot read {path}: {exc.strerror or exc}") from exc
    out.size = len(data)
    if not data:
        return out
    lines = data.split(b"\n")
    terminated = data.endswith(b"\n")
    if terminated:
        lines = lines[:-1]
    offset = 0
    for number, raw in enumerate(lines, 1):
        last_open = number == len(lines) and not terminated
        why = None
        try:
            rec = json.loads(raw.decode("utf-8"))
            if not isinstance(rec, dict):
                why = f"a JSON {type(rec).__name__}, not an object"
            elif type(rec.get("iteration")) is not int:
                why = "no integer 'iteration'"
            elif rec["iteration"] != number - 1:
                why = f"iteration {rec['iteration']}, expected {number - 1} (lines are iterations 0, 1, ... in order)"
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            if last_open:  # a kill in the middle of the last append
                out.torn = True
                return out
            why = f"not JSON ({str(exc).splitlines()[0]})"
        if why is not None:
            raise RunDirError(f"corrupt {path}, line {number}: {why}; repair or remove that line by hand "
                              f"(no command deletes metrics lines)")
        out.records.append(rec)
        offset += len(raw) + (0 if last_open else 1)
        out.valid_bytes = offset
        out.unterminated = last_open
    return out


def run_dirs(root: str | os.PathLike) -> list[Path]:
    """Every run directory under ``root``, any depth (a folder holding config.yaml; Ray's ``_ray`` bookkeeping
    skipped), sorted."""
    root = Path(root)
    return [p.parent for p in sorted(root.rglob(CONFIG)) if "_ray" not in p.relative_to(root).parts]


def read_metrics(run_dir: str | os.PathLike) -> list[dict]:
    """Every record of ``run_dir/metrics.jsonl`` (strict: RunDirError for a malformed line; a torn last line is
    not a record); [] where there is no file."""
    return scan_metrics(run_dir).records


def evaluated(record: Mapping[str, Any]) -> bool:
    """Whether a metrics record holds an evaluation (with ``eval.every`` > 1 some iterations have none)."""
    return "test_return" in record


def check_resume(m: MetricsFile, ckpt_iteration: int | None, iterations: int, restart_flag: str = "--restart") -> int:
    """The number of completed iterations a resume continues from, given the metrics and the checkpoint's
    iteration (None: no checkpoint); RunDirError for any state a kill cannot leave. Writes nothing."""
    n = len(m.records)
    if ckpt_iteration is None:
        if n and n >= iterations:
            return n  # a results tree (config.yaml + metrics.jsonl only): complete
        if n:
            raise RunDirError(f"{m.path.parent / CHECKPOINT} is missing but {m.path} holds {n} completed iteration(s); "
                              f"the run cannot continue without it: rerun with {restart_flag} to delete the run's "
                              f"buffer, metrics and checkpoint and start over")
        return 0
    done = ckpt_iteration + 1
    if n > done:
        raise RunDirError(f"{m.path} holds {n} iteration(s) but {m.path.parent / CHECKPOINT} is of iteration "
                          f"{ckpt_iteration} (lines from another process or another run); nothing was changed: rerun "
                          f"with {restart_flag} to start over")
    if n < done - 1:
        raise RunDirError(f"{m.path} holds {n} iteration(s) but {m.path.parent / CHECKPOINT} is of iteration "
                          f"{ckpt_iteration}: metrics lines are missing; rerun with {restart_flag} to start over")
    return done


def repair_metrics(m: MetricsFile, ckpt: dict | None) -> list[dict]:
    """After ``check_resume``: drop a torn last line, end the file with a newline and append the checkpoint's
    record where the kill came between checkpoint and metrics line; the resumed run's records. A valid file
    is left byte-identical."""
    from domino.utils import append_jsonl, atomic_write_bytes

    records = list(m.records)
    if m.torn or m.unterminated or (not records and m.size):
        data = m.path.read_bytes()[: m.valid_bytes] if m.valid_bytes else b""
        atomic_write_bytes(m.path, data + (b"\n" if m.unterminated else b""))
    elif not m.path.exists():
        atomic_write_bytes(m.path, b"")
    if ckpt is not None and len(records) == ckpt["iteration"]:
        append_jsonl(m.path, ckpt["record"])  # killed between checkpoint and metrics line
        records.append(ckpt["record"])
    return records


# ----------------------------------------------------------------------------------------------
# config.yaml and checkpoint.pt
# ----------------------------------------------------------------------------------------------
def load_run_config(run_dir: str | os.PathLike):
    """The ``C.RunConfig`` of a model-based (or reference-agent) run directory; RunDirError otherwise."""
    from domino import config as C

    run_dir = Path(run_dir)
    path = run_dir / CONFIG
    if run_dir.is_file():
        raise RunDirError(f"{str(run_dir)!r} is a file, not a run directory")
    if not run_dir.is_dir():
        raise RunDirError(f"run directory {str(run_dir)!r} does not exist")
    if not path.exists():
        raise RunDirError(f"{str(run_dir)!r} is not a run directory (no {CONFIG})")
    try:
        data = yaml.safe_load(path.read_text())
        if not isinstance(data, dict):
            raise ValueError("not a mapping")
    except (yaml.YAMLError, ValueError, UnicodeDecodeError) as exc:
        raise RunDirError(f"corrupt {path}: {str(exc).splitlines()[0]}") from exc
    except OSError as exc:
        raise RunDirError(f"cannot read {path}: {exc.strerror or exc}") from exc
    if data.get("kind") == "ppo":  # a `domino train-ppo` run directory (domino.training.ppo)
        raise RunDirError(f"{str(run_dir)!r} is a PPO run directory (made by `domino train-ppo`), not a model-based "
                          f"one: resume or extend it with `domino train-ppo --out {run_dir}`; `domino evaluate "
                          f"{run_dir}` evaluates it")
    try:
        return C.from_dict(data)
    except ValueError as exc:
        raise RunDirError(f"corrupt {path}: {str(exc).splitlines()[0]}") from exc


def write_config(run_dir: str | os.PathLike, data: dict) -> None:
    from domino.utils import atomic_write_text

    atomic_write_text(Path(run_dir) / CONFIG, yaml.safe_dump(data, sort_keys=False))


def load_checkpoint(run_dir: str | os.PathLike) -> dict | None:
    """``run_dir/checkpoint.pt`` (None where there is none); RunDirError for a file that does not load."""
    import torch

    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        return None
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001  (any unpickling failure means a corrupt file)
        raise RunDirError(f"corrupt checkpoint {path}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from exc
    if not isinstance(ckpt, dict) or type(ckpt.get("iteration")) is not int or not isinstance(ckpt.get("record"), dict):
        raise RunDirError(f"corrupt checkpoint {path}: not a domino checkpoint (no iteration and record)")
    return ckpt


def config_diff(a: dict, b: dict, prefix: str = "", opaque: tuple[str, ...] = ()) -> list[str]:
    """``"key: saved vs requested"`` for every differing (dotted) key; ``opaque`` keys are named, not expanded."""
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k, "<unset>"), b.get(k, "<unset>")
        if isinstance(va, dict) and isinstance(vb, dict) and k not in opaque:
            out += config_diff(va, vb, f"{prefix}{k}.", opaque)
        elif va != vb:
            out.append(f"{prefix}{k}" if k in opaque else f"{prefix}{k}: {va!r} vs {vb!r}")
    return out


def prepare_run_dir(cfg, run_dir: str | os.PathLike):
    """Check ``run_dir`` against ``cfg`` (more or fewer iterations allowed, the caller decides; another
    ``eval.every`` allowed: ``C.run_identity``) and return the saved ``C.RunConfig``, or None for a fresh
    directory; RunDirError listing every difference. Writes nothing."""
    from domino import config as C

    run_dir = Path(run_dir)
    if not (run_dir / CONFIG).exists():
        return None
    saved_cfg = load_run_config(run_dir)
    saved, wanted = C.to_dict(saved_cfg), C.to_dict(cfg)
    diff = config_diff(C.run_identity(saved), C.run_identity(wanted))
    if diff:
        presets = (f"saved preset {saved['preset']!r}, requested {wanted['preset']!r}" if saved["preset"] != wanted["preset"]
                   else f"both preset {saved['preset']!r}")
        raise RunDirError(
            f"run directory {str(run_dir)!r} was made with another config ({presets}; {len(diff)} difference(s), "
            f"saved vs requested: {'; '.join(diff)}); use another --out, or `--out {run_dir}` alone to resume it"
        )
    return saved_cfg


def check_iterations(run_dir: Path, saved: int | None, requested: int, completed: int, key: str = "iterations") -> None:
    """Refuse fewer iterations than the run directory's config or its completed iterations (never shrink a run)."""
    floor = max(saved or 0, completed)
    if requested < floor:
        raise RunDirError(f"{key}={requested} is fewer than run directory {str(run_dir)!r} already has ({floor}, "
                          f"{completed} completed); a run is never shortened: give {key} >= {floor}, or another --out")


def restart_run_dir(run_dir: str | os.PathLike) -> None:
    """Delete what a run has done (buffer, metrics, checkpoint, TensorBoard events); config.yaml stays."""
    run_dir = Path(run_dir)
    for name in (CHECKPOINT, METRICS):
        (run_dir / name).unlink(missing_ok=True)
    for name in (BUFFER, TB):
        if (run_dir / name).is_dir():
            shutil.rmtree(run_dir / name)


def drop_episodes(buffer: Path, keep: int) -> None:
    """Delete buffered episodes with index >= ``keep`` (written by an iteration that did not complete)."""
    for path in Path(buffer).glob("episode_*.npz"):
        try:
            index = int(path.stem.split("_")[1])
        except (IndexError, ValueError):
            continue
        if index >= keep:
            path.unlink()


class ExtendOnFirstRecord(list):
    """The records list of a resumed run whose config.yaml must be rewritten (``iterations`` extended): the
    first record appended (after that iteration's checkpoint and metrics line are written) rewrites it."""

    def __init__(self, records: list[dict], on_first: Any) -> None:
        super().__init__(records)
        self._on_first = on_first

    def append(self, record: dict) -> None:  # noqa: D102
        super().append(record)
        if self._on_first is not None:
            on_first, self._on_first = self._on_first, None
            on_first()
