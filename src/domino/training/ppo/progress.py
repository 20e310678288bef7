"""Progress of a PPO run: a rich bar over env steps in a terminal, one plain line per iteration otherwise."""

from __future__ import annotations

import sys
import time
from typing import Callable

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from domino.envs import env_info
from domino.training.ppo.config import PPOConfig


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


class PPOProgress:
    """A rich bar over env steps in a terminal; one plain line per iteration (evaluation) otherwise."""

    def __init__(self, enabled: bool, cfg: PPOConfig, done_steps: int, log: Callable[[str], None]) -> None:
        self.enabled, self.cfg, self.log = enabled, cfg, log
        self.tty = enabled and sys.stderr.isatty()
        self.total = cfg.total_updates * cfg.batch_size
        self.t0, self.steps0 = time.perf_counter(), done_steps
        if self.tty:
            self.progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(bar_width=24), MofNCompleteColumn(),
                                     TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                     TextColumn("{task.fields[info]}"), console=Console(stderr=True))
            self.progress.start()
            self.task = self.progress.add_task(f"{cfg.method} {env_info(cfg.env).alias} env steps", total=self.total,
                                               completed=done_steps, info="")

    def advance(self, n: int) -> None:
        if self.tty:
            self.progress.update(self.task, advance=n)

    def done(self, it: int, r: dict) -> None:
        if not self.enabled:
            return
        line = (f"iteration {it} (of 0-{self.cfg.iterations - 1}) done: {r['env_steps']} env steps  test_return "
                f"{_fmt(r['test_return'])}  train_return {_fmt(r['train_return'])}  collect_return {_fmt(r['collect_return'])}  "
                f"kl {r['kl']:.4f}  ({r['steps_per_s']:.0f} steps/s, {r['eval_s']:.1f}s eval)")
        left = self.total - r["env_steps"]
        rate = (r["env_steps"] - self.steps0) / max(time.perf_counter() - self.t0, 1e-9)
        if left > 0 and rate > 0:
            line += f", ETA {left / rate / 60:.1f} min"
        if self.tty:
            self.progress.update(self.task, info=f"test {_fmt(r['test_return'])}")
            self.progress.console.print(line, soft_wrap=True)
        else:
            self.log(line)

    def close(self) -> None:
        if self.tty:
            self.progress.stop()
