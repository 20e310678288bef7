"""Kill + resume at every boundary of an iteration, deterministically (the loop's ``DOMINO_CRASH_AT`` hook).

A run is SIGKILLed (a subprocess of ``python -m domino.cli train``) right after a chosen step of a chosen
iteration, then resumed with ``domino train --out DIR`` alone (the saved config); the resumed run must equal an
uninterrupted one: the same metrics (timing keys excluded) and the same buffer, episode by episode.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from domino import config as C
from domino.cli import app
from domino.data import TrajectoryStore
from domino.runs import read_metrics
from domino.training.loop import TIMING_KEYS, CRASH_AT, CRASH_BOUNDARIES, train

TIMING = TIMING_KEYS
ITERATIONS, EPISODES = 3, 2  # smoke: 2 episodes per iteration
SETS = [f"iterations={ITERATIONS}", "collect.episode_length=12", "eval.episode_length=8"]
ARGS = ["train", "--env", "pendulum-m-l", "--method", "domino", "--preset", "smoke", "--no-progress"]
for _s in SETS:
    ARGS += ["--set", _s]

# boundary:iteration -> (episodes in the buffer, checkpoint iteration or None, metrics lines) right after the kill
CASES = {
    "buffer-partial:0": (1, None, 0),  # the first of iteration 0's two episodes written, nothing else yet
    "buffer-partial:1": (3, 0, 1),
    "buffer:1": (4, 0, 1),  # all of iteration 1's episodes written, no checkpoint of it (= killed while training)
    "checkpoint:1": (4, 1, 1),  # checkpoint of iteration 1 written, its metrics line not yet
    "metrics:1": (4, 1, 2),  # iteration 1 complete (the kill comes before anything of iteration 2)
}


def strip(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("reference") / "run"
    cfg = C.build_config("pendulum-m-l", "domino", "smoke", 0, C.parse_overrides(SETS))
    train(cfg, run, progress=False, log=lambda m: None)
    return run


@pytest.fixture(scope="module")
def crashed(tmp_path_factory) -> dict[str, Path]:
    """One killed run directory per case; the subprocesses run two at a time."""
    root = tmp_path_factory.mktemp("crashed")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    runs, pending, running = {}, list(CASES), []
    while pending or running:
        while pending and len(running) < 2:
            case = pending.pop(0)
            runs[case] = root / case.replace(":", "-")
            proc = subprocess.Popen([sys.executable, "-m", "domino.cli", *ARGS, "--out", str(runs[case])],
                                    env={**env, CRASH_AT: case}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            running.append((case, proc))
        case, proc = running.pop(0)
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == -signal.SIGKILL, (case, proc.returncode, err)  # it died at the hook
    runs["torn"] = root / "torn"  # a pristine copy for the torn-line case (the parametrised test resumes the original)
    shutil.copytree(runs["checkpoint:1"], runs["torn"])
    return runs


def _assert_same_buffer(run: Path, reference: Path) -> None:
    names = sorted(p.name for p in (run / "buffer").iterdir())
    assert names == sorted(p.name for p in (reference / "buffer").iterdir())  # no stray or temp files either
    got, want = TrajectoryStore.load(run / "buffer"), TrajectoryStore.load(reference / "buffer")
    assert len(got) == len(want) == ITERATIONS * EPISODES
    for a, b in zip(got.episodes, want.episodes):
        for field in ("obs", "act", "rew"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        assert (a.env_key, a.confounders) == (b.env_key, b.confounders)


def _resume(run: Path) -> str:
    """``domino train --out RUN`` alone: resume with the saved config; returns stderr."""
    res = CliRunner().invoke(app, ["train", "--out", str(run), "--no-progress"])
    assert res.exit_code == 0, res.output
    return res.stderr


def test_boundaries_are_the_documented_ones():
    assert set(CRASH_BOUNDARIES) == {case.split(":")[0] for case in CASES}


@pytest.mark.parametrize("case", list(CASES))
def test_kill_at_boundary_then_resume_equals_uninterrupted_run(case, crashed, reference):
    run = crashed[case]
    n_episodes, ckpt_it, n_lines = CASES[case]
    on_disk = sorted(p.name for p in (run / "buffer").iterdir()) if (run / "buffer").exists() else []
    assert on_disk == [f"episode_{i:06d}.npz" for i in range(n_episodes)]  # the kill came exactly there
    ckpt = run / "checkpoint.pt"
    assert (torch.load(ckpt, weights_only=False)["iteration"] if ckpt.exists() else None) == ckpt_it
    assert len(read_metrics(run)) == n_lines
    err = _resume(run)
    done = (ckpt_it + 1) if ckpt_it is not None else 0
    if done:
        assert f"resuming after iteration {done - 1} ({done * EPISODES} episodes in the buffer)" in err
    else:
        assert "resuming" not in err
    assert strip(read_metrics(run)) == strip(read_metrics(reference))
    assert [r["iteration"] for r in read_metrics(run)] == list(range(ITERATIONS))
    assert read_metrics(run)[-1]["env_steps"] == ITERATIONS * EPISODES * 12
    _assert_same_buffer(run, reference)


def test_torn_last_metrics_line_then_resume(crashed, reference):
    """Killed while appending iteration 1's metrics line (checkpoint written): half a JSON line at the end."""
    run = crashed["torn"]
    line = (run / "metrics.jsonl").read_text()
    assert line.count("\n") == 1
    ref_line = (reference / "metrics.jsonl").read_text().splitlines()[1]
    with open(run / "metrics.jsonl", "a") as f:
        f.write(ref_line[: len(ref_line) // 2])  # no newline: torn
    assert len(read_metrics(run)) == 1  # the torn line is not a record
    err = _resume(run)
    assert "resuming after iteration 1 (4 episodes in the buffer)" in err
    text = (run / "metrics.jsonl").read_text()
    assert text.endswith("\n") and len(text.splitlines()) == ITERATIONS  # the torn bytes are gone
    assert strip(read_metrics(run)) == strip(read_metrics(reference))
    _assert_same_buffer(run, reference)
