"""The loop's progress: a rich bar in a terminal, one plain line per phase and iteration otherwise."""

from __future__ import annotations

import sys
import time
from typing import Callable

from domino import config as C
from domino import runs
from domino.envs import env_info


class LoopProgress:
    """Progress of ``train``: a rich bar in a terminal; one plain line per phase and iteration otherwise.

    Iterations are numbered from 0, as in metrics.jsonl (``iteration 9`` is the 10th and last of 10).
    """

    def __init__(self, enabled: bool, cfg: C.RunConfig, start: int, log: Callable[[str], None] = print) -> None:
        self.enabled, self.cfg, self.log = enabled, cfg, log
        self.tty = enabled and sys.stderr.isatty()
        self.task = None
        self.name, self.unit, self.info = "", "", ""
        self.t_start, self.start = time.perf_counter(), start
        if not self.tty:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(bar_width=24), MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
            console=Console(stderr=True),
        )
        self.progress.start()
        self.overall = self.progress.add_task(f"{cfg.method} {env_info(cfg.env).alias} iterations done",
                                              total=cfg.iterations, completed=start, rate="", info="")

    def message(self, text: str) -> None:
        if self.tty:
            self.progress.console.print(text, soft_wrap=True)  # never wrap (paths stay whole)
        elif self.enabled:
            self.log(text)

    def _end_phase(self) -> None:
        if not self.enabled or not self.name:
            return
        if self.tty:
            self.progress.remove_task(self.task)
        else:
            dt = time.perf_counter() - self.t0
            self.log(f"iteration {self.it} {self.name}: {self.count} {self.unit} in {dt:.1f} s "
                     f"({self.count / max(dt, 1e-9):.1f} {self.unit}/s){' ' + self.info if self.info else ''}")
        self.name = ""

    def phase(self, it: int, name: str, total: int) -> None:
        if not self.enabled:
            return
        self._end_phase()
        self.it, self.name, self.unit, self.info = it, name, "epochs" if name == "train" else "env steps", ""
        self.t0, self.count = time.perf_counter(), 0
        if self.tty:
            last = self.cfg.iterations - 1
            self.task = self.progress.add_task(f"  iteration {it} (of 0-{last}) {name}", total=total, rate="", info="")

    def advance(self, n: int, **info: float) -> None:
        if not self.enabled or not self.name:
            return
        self.count += n
        self.info = " ".join(f"{k}={v:.3g}" for k, v in info.items())
        if self.tty:
            rate = self.count / max(time.perf_counter() - self.t0, 1e-9)
            self.progress.update(self.task, advance=n, rate=f"{rate:7.1f} {self.unit}/s", info=self.info)

    def estimate(self, seconds_per_env_step: float, env_steps_per_iteration: int) -> None:
        """Say how long an iteration's planning will take, from the first timed control steps; warn past an hour."""
        if not self.enabled:
            return
        minutes = seconds_per_env_step * env_steps_per_iteration / 60.0
        text = (f"planning: {1e3 * seconds_per_env_step:.1f} ms per env step -> about {minutes:.1f} min of planning "
                f"per iteration ({env_steps_per_iteration} env steps of collection + evaluation; training comes on top)")
        if minutes > 60 and self.cfg.device == "cpu":
            text += (f"; WARNING: over an hour per iteration on CPU (preset {self.cfg.preset!r}): "
                     "consider --preset fast, or a GPU with --set device=cuda")
        self.message(text)

    def done(self, it: int, record: dict) -> None:
        if not self.enabled:
            return
        self._end_phase()
        evaluated = runs.evaluated(record)
        if self.tty:
            info = f"test {record['test_return']:.1f} train {record['train_return']:.1f}" if evaluated else ""
            self.progress.update(self.overall, completed=it + 1, info=info)
        left = self.cfg.iterations - 1 - it
        per_it = (time.perf_counter() - self.t_start) / (it + 1 - self.start)
        eta = f", ETA {left * per_it / 60:.1f} min for the {left} iteration(s) left" if left else ""
        numbers = (f"test_return {record['test_return']:.2f}  train_return {record['train_return']:.2f}  "
                   f"pred_error_test {record['pred_error_test']:.4g}" if evaluated
                   else f"not evaluated (eval.every {self.cfg.eval.every})")
        self.message(
            f"iteration {it} (of 0-{self.cfg.iterations - 1}) done: {numbers}  ({record['collect_s']:.0f}s collect, "
            f"{record['train_s']:.0f}s train, {record['eval_s']:.0f}s eval){eta}"
        )

    def close(self) -> None:
        if self.tty:
            self.progress.stop()
