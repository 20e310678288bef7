"""`domino collect`: a run's small outputs copied into a committed results tree (finished runs there, unfinished
ones to their own tree, later replaced); buffers and checkpoints never; another run's copy never overwritten."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from domino import config as C
from domino.cli import app
from domino.experiments.collect import SMALL_FILES, collect
from domino.experiments.report import load_runs
from domino.experiments.status import tree_status
from domino.runs import RunDirError


def _run(root: Path, name: str, lines: int, iterations: int = 3, seed: int = 0) -> Path:
    """A run directory with ``lines`` of ``iterations`` metrics lines, a checkpoint, a buffer and visualize output."""
    run = root / "pendulum-m-l" / name
    (run / "buffer").mkdir(parents=True)
    cfg = C.build_config("pendulum-m-l", "domino", "smoke", seed, {"iterations": iterations})
    (run / "config.yaml").write_text(yaml.safe_dump(C.to_dict(cfg), sort_keys=False))
    rec = {"env_steps": 100, "test_return": -1.0, "test_return_by_setting": {"mass=1.0,length=1.0": -1.0}}
    (run / "metrics.jsonl").write_text("".join(json.dumps({**rec, "iteration": i}) + "\n" for i in range(lines)))
    (run / "checkpoint.pt").write_bytes(b"weights")
    (run / "buffer" / "ep0.npz").write_bytes(b"data")
    (run / "visualize").mkdir()
    (run / "visualize" / "visualize.json").write_text("{}")
    (run / "visualize" / "pca.png").write_bytes(b"png")
    return run


def test_finished_runs_go_to_the_tree_unfinished_ones_to_theirs_and_are_replaced(tmp_path: Path) -> None:
    src, dest, wip = tmp_path / "src", tmp_path / "results", tmp_path / "unfinished"
    done, going = _run(src, "domino-smoke-s0", 3), _run(src, "domino-smoke-s1", 1, seed=1)
    (done / "evaluate.json").write_text("")  # an interrupted `domino evaluate --json > evaluate.json`: not copied
    kept = {k.source.name: k for k in collect(src, dest, wip)}
    assert (kept["domino-smoke-s0"].target, kept["domino-smoke-s0"].finished) == (dest / "pendulum-m-l" / done.name, True)
    assert (kept["domino-smoke-s1"].target, kept["domino-smoke-s1"].done) == (wip / "pendulum-m-l" / going.name, 1)
    copied = sorted(str(p.relative_to(dest / "pendulum-m-l" / done.name)) for p in (dest / "pendulum-m-l" / done.name).rglob("*") if p.is_file())
    assert copied == ["config.yaml", "metrics.jsonl", "visualize/visualize.json"]  # no checkpoint, buffer or PNG
    assert all((dest / "pendulum-m-l" / done.name / f).read_bytes() == (done / f).read_bytes()
               for f in SMALL_FILES if (done / f).exists() and f != "evaluate.json")
    assert [r.seed for r in load_runs(dest)] == [0]  # what `domino report` reads
    # the unfinished run finishes: its copy moves to the tree and the unfinished tree is left empty of it
    (going / "metrics.jsonl").write_text((done / "metrics.jsonl").read_text())
    assert all(k.finished for k in collect(src, dest, wip))
    assert (dest / "pendulum-m-l" / going.name / "metrics.jsonl").exists() and not (wip / "pendulum-m-l" / going.name).exists()
    _run(src, "domino-smoke-s2", 1, seed=2)  # without --unfinished an unfinished run is skipped
    assert [k.source.name for k in collect(src, tmp_path / "only")] == ["domino-smoke-s0", "domino-smoke-s1"]


def test_refuses_another_run_or_fewer_iterations_before_writing_anything(tmp_path: Path) -> None:
    src, dest = tmp_path / "src", tmp_path / "results"
    run = _run(src, "domino-smoke-s0", 3)
    collect(src, dest)
    (run / "config.yaml").write_text((run / "config.yaml").read_text().replace("iterations: 3", "iterations: 1"))
    with pytest.raises(RunDirError, match="holds another run"):
        collect(src, dest)
    other = tmp_path / "src2"
    _run(other, "domino-smoke-s0", 2, iterations=2)
    with pytest.raises(RunDirError, match="holds another run"):
        collect(other, dest)
    assert len((dest / "pendulum-m-l" / "domino-smoke-s0" / "metrics.jsonl").read_text().splitlines()) == 3


def test_fewer_iterations_of_the_same_run_are_not_collected_over_more(tmp_path: Path) -> None:
    src, dest, wip = tmp_path / "src", tmp_path / "results", tmp_path / "wip"
    run = _run(src, "domino-smoke-s0", 2)
    collect(src, dest, wip)
    (run / "metrics.jsonl").write_text((run / "metrics.jsonl").read_text().splitlines(keepends=True)[0])
    with pytest.raises(RunDirError, match="holds 2 iterations"):
        collect(src, dest, wip)


def test_cli_prints_one_line_per_run_and_rejects_a_missing_source(tmp_path: Path) -> None:
    _run(tmp_path / "src", "domino-smoke-s0", 3)
    res = CliRunner().invoke(app, ["collect", str(tmp_path / "src"), str(tmp_path / "results")])
    assert res.exit_code == 0 and res.output.startswith("finished (3 of 3 iterations): ")
    res = CliRunner().invoke(app, ["collect", str(tmp_path / "nope"), str(tmp_path / "results")])
    assert res.exit_code == 2 and "is not a directory" in res.output


def test_report_collect_and_status_walk_the_same_run_dirs_and_skip_rays_bookkeeping(tmp_path: Path) -> None:
    src = tmp_path / "src"
    run = _run(src, "domino-smoke-s0", 3)
    ray_copy = src / "_ray" / "trial" / "pendulum-m-l" / "domino-smoke-s0"  # a config.yaml in Ray's bookkeeping
    ray_copy.mkdir(parents=True)
    for f in ("config.yaml", "metrics.jsonl"):
        (ray_copy / f).write_bytes((run / f).read_bytes())
    assert [r.path for r in load_runs(src)] == [run]  # the report would count seed 0 twice otherwise
    assert [k.source for k in collect(src, tmp_path / "results")] == [run]
    assert [s.path for s in tree_status(src)] == [run]
