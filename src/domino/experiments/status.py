"""``domino status``: where each run directory under a folder stands (iterations done of planned, env steps, wall
time, the writing process), for runs left going in the background or across sessions. Reads only."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from domino.experiments.collect import planned_iterations
from domino.runs import CHECKPOINT, PEER_STATE, read_metrics, run_dirs, writer_pid


@dataclass(frozen=True)
class RunStatus:
    """One run directory: its completed iterations of ``total``, the last one's env steps and wall seconds."""

    path: Path
    done: int
    total: int
    env_steps: int | None
    wall_s: float | None
    writer: int | None  # pid of the process writing it now
    checkpoint: bool

    @property
    def state(self) -> str:
        if self.writer is not None:
            return f"running (pid {self.writer})"
        if self.done >= self.total:
            return "finished"
        return "stopped: resumable" if self.checkpoint or not self.done else "stopped: no checkpoint"


def run_status(run_dir: Path) -> RunStatus:
    """The status of one run directory (``config.yaml`` present; RunDirError for corrupt metrics)."""
    records = read_metrics(run_dir)
    last = records[-1] if records else {}
    return RunStatus(run_dir, len(records), planned_iterations(run_dir), last.get("env_steps"), last.get("wall_s"),
                     writer_pid(run_dir), (run_dir / CHECKPOINT).exists() or (run_dir / PEER_STATE).exists())


def tree_status(root: Path) -> list[RunStatus]:
    """Every run directory under ``root`` (any depth, Ray's ``_ray`` bookkeeping skipped), sorted by path."""
    return [run_status(d) for d in run_dirs(root)]


def format_status(rows: list[RunStatus], root: Path) -> str:
    """A plain-text table, one line per run, and a count of each state."""
    lines = [f"{'run':<48} {'iterations':>10} {'env steps':>10} {'wall min':>9}  state"]
    for r in rows:
        name = str(r.path.relative_to(root)) if r.path != root else r.path.name
        steps = "-" if r.env_steps is None else str(r.env_steps)
        wall = "-" if r.wall_s is None else f"{r.wall_s / 60:.1f}"
        lines.append(f"{name:<48} {f'{r.done}/{r.total}':>10} {steps:>10} {wall:>9}  {r.state}")
    counts = Counter(r.state.split(" (")[0] for r in rows)  # "running (pid N)" counts as running
    lines.append(", ".join(f"{n} {k}" for k, n in counts.items()) or f"no run directories under {root}")
    return "\n".join(lines)
