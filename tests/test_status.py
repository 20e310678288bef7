"""`domino status`: iterations done of planned, env steps, wall and the writer of each run directory under a folder."""

import json
import os
import subprocess
import sys

import yaml
from typer.testing import CliRunner

from domino import config as C
from domino.cli import app
from domino.experiments.status import tree_status
from domino.runs import CHECKPOINT, LOCK, locked, writer_pid

runner = CliRunner()


def _run(root, name, done, iterations=3):
    run = root / "pendulum-m-l" / name
    run.mkdir(parents=True)
    cfg = C.to_dict(C.build_config("pendulum-m-l", "vanilla", "smoke", 0, C.parse_overrides([f"iterations={iterations}"])))
    (run / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    lines = [json.dumps({"iteration": i, "env_steps": 100 * (i + 1), "wall_s": 60.0 * (i + 1)}) for i in range(done)]
    (run / "metrics.jsonl").write_text("".join(line + "\n" for line in lines))
    return run


def test_status_reads_each_run_and_its_writer_without_locking(tmp_path):
    _run(tmp_path, "done-s0", 3)
    resumable = _run(tmp_path, "cut-s0", 2)
    (resumable / CHECKPOINT).write_bytes(b"x")
    _run(tmp_path, "copied-s0", 1)  # a results tree's unfinished copy: metrics, no checkpoint
    busy = _run(tmp_path, "busy-s0", 1)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (resumable / LOCK).write_text(dead.stdout)  # a killed writer's lock file: its pid is gone
    assert writer_pid(resumable) is None
    with locked(busy):
        rows = {r.path.name: r for r in tree_status(tmp_path)}
        res = runner.invoke(app, ["status", str(tmp_path)])
    assert {n: (r.done, r.total, r.env_steps, r.state) for n, r in rows.items()} == {
        "done-s0": (3, 3, 300, "finished"),
        "cut-s0": (2, 3, 200, "stopped: resumable"),
        "copied-s0": (1, 3, 100, "stopped: no checkpoint"),
        "busy-s0": (1, 3, 100, f"running (pid {os.getpid()})"),
    }
    assert res.exit_code == 0, res.output
    out = res.stdout.splitlines()
    assert out[0].split() == ["run", "iterations", "env", "steps", "wall", "min", "state"]
    assert "pendulum-m-l/cut-s0" in res.stdout and "2/3" in res.stdout and " 2.0 " in res.stdout
    assert out[-1] == "1 running, 1 stopped: no checkpoint, 1 stopped: resumable, 1 finished"
    bad = runner.invoke(app, ["status", str(tmp_path / "nope")])
    assert bad.exit_code == 2 and "is not a directory of run directories" in bad.stderr
