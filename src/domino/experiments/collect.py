"""``domino collect``: the small outputs of run directories (config, metrics, sweep variant, what ``domino
visualize`` measured, ``domino evaluate --json`` saved as ``evaluate.json``; never a buffer or checkpoint) copied
into a results tree that is committed, so a table too big for one session fills up over several and ``domino
report`` regenerates it from the repository. A finished run goes to the tree, an unfinished one (optionally) to a
tree of its own, which its finished copy later replaces."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from domino.runs import (CONFIG, METRICS, VISUALIZE_JSON, VISUALIZE_MD, RunDirError, load_run_config, read_metrics,
                         run_dirs)
from domino.training.ppo import load_ppo_config
from domino.utils import atomic_write_bytes

SMALL_FILES = (CONFIG, METRICS, "variant.yaml", "evaluate.json", VISUALIZE_JSON, VISUALIZE_MD)


@dataclass(frozen=True)
class Kept:
    """One run directory collected: where it went and how many of its iterations it holds."""

    source: Path
    target: Path
    done: int
    total: int

    @property
    def finished(self) -> bool:
        return self.done >= self.total


def planned_iterations(run_dir: Path) -> int:
    """How many metrics lines a run directory holds when finished (model-based, reference, PPO or peer run)."""
    data = yaml.safe_load((run_dir / CONFIG).read_text()) or {}
    if data.get("kind") == "ppo":
        return load_ppo_config(run_dir).iterations
    if data.get("kind") == "peer":  # benchmarks/peer_pets.py: its own config, iterations at the top
        return int(data["iterations"])
    return load_run_config(run_dir).iterations


def _check_target(k: Kept) -> None:
    """Refuse to overwrite another run's outputs or a copy that holds more iterations than the source."""
    if not (k.target / CONFIG).exists():
        return
    if (k.target / CONFIG).read_bytes() != (k.source / CONFIG).read_bytes():
        raise RunDirError(f"{str(k.target)!r} holds another run (its {CONFIG} differs from "
                          f"{str(k.source / CONFIG)!r}); collect into another folder")
    have = len(read_metrics(k.target))
    if have > k.done:
        raise RunDirError(f"{str(k.target)!r} holds {have} iterations, {str(k.source)!r} only {k.done}: not overwritten")


def collect(source: Path, dest: Path, unfinished: Path | None = None) -> list[Kept]:
    """Copy the small outputs of every run directory under ``source`` (any depth; ``_ray`` bookkeeping skipped; empty
    files left out) to
    the same relative path under ``dest`` if finished, else under ``unfinished`` (skipped without one). A finished
    run's earlier copy under ``unfinished`` is removed. RunDirError before anything is written if a target holds
    another run or more iterations."""
    source, dest = Path(source), Path(dest)
    plan: list[Kept] = []
    for run_dir in run_dirs(source):
        done = len(read_metrics(run_dir))  # each metrics file read once
        if not done:
            continue
        total = planned_iterations(run_dir)
        root = dest if done >= total else unfinished
        if root is not None:
            plan.append(Kept(run_dir, Path(root) / run_dir.relative_to(source), done, total))
    for k in plan:
        _check_target(k)
    for k in plan:
        for name in SMALL_FILES:  # an empty file (e.g. `domino evaluate --json > F` interrupted) is not an output
            if (k.source / name).is_file() and (k.source / name).stat().st_size:
                atomic_write_bytes(k.target / name, (k.source / name).read_bytes())
        stale = Path(unfinished) / k.source.relative_to(source) if unfinished is not None and k.finished else None
        if stale is not None and stale.resolve() != k.target.resolve():
            _remove_copy(stale)
    return plan


def _remove_copy(copy: Path) -> None:
    """Delete the small outputs of an earlier copy and the folders they leave empty (nothing else)."""
    for name in SMALL_FILES:
        (copy / name).unlink(missing_ok=True)
    for folder in (copy / "visualize", copy):
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
