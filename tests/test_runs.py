"""The run-directory contract (domino.runs, issue 22): one writer at a time, strict metrics that no command
truncates, a missing checkpoint refused (``--restart`` starts over), config.yaml rewritten only after the work
it describes, a complete results tree (config.yaml + metrics.jsonl) read as finished."""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from domino import config as C
from domino import runs
from domino.cli import app
from domino.runs import RunDirError, read_metrics

cli = CliRunner()
from domino.training.loop import TIMING_KEYS as TIMING  # noqa: E402
SETS = ["--set", "collect.episode_length=10", "--set", "eval.episode_length=5"]
ARGS = ["train", "--env", "pendulum-m-l", "--method", "vanilla", "--preset", "smoke", "--no-progress", *SETS]


def run(*args):
    return cli.invoke(app, [str(a) for a in args])


def error_line(res) -> str:
    """The one stderr line of a refused command (exit status 2, no traceback)."""
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in res.output, res.output
    return lines[0]


def strip(records):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


def snapshot(run_dir: Path) -> dict[str, str]:
    """Every file under ``run_dir`` -> its sha256 (what "left unchanged" compares)."""
    return {str(p.relative_to(run_dir)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(run_dir.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A finished 3-iteration vanilla run (smoke, 10-step collection episodes); tests copy it."""
    out = tmp_path_factory.mktemp("finished") / "run"
    res = run(*ARGS, "--out", out, "--set", "iterations=3")
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture()
def copy(finished, tmp_path):
    def make(name: str = "run") -> Path:
        dest = tmp_path / name
        shutil.copytree(finished, dest)
        return dest
    return make


def test_derive_seed_is_the_loops_formula():
    assert [runs.derive_seed(0, 0, 0), runs.derive_seed(0, 1, 2, 3), runs.derive_seed(7, 4), runs.derive_seed(12345, 0),
            runs.derive_seed(2**31 - 1, 9, 1, 5)] == [821328062, 1750788034, 1188230234, 540902268, 739125112]
    from domino.training import loop, ppo

    assert loop._seed is runs.derive_seed and ppo._seed is runs.derive_seed


# ---- one writer ---------------------------------------------------------------------------------------------------
def test_a_second_writer_is_refused_while_the_first_holds_the_lock(copy):
    out = copy()
    before = snapshot(out)
    fd = os.open(out / ".lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # what a running `domino train` holds
        os.write(fd, b"4242\n")
        for res in (run("train", "--out", out, "--no-progress", "--set", "iterations=4"),
                    run(*ARGS, "--out", out, "--set", "iterations=3")):
            assert error_line(res) == (f"error: run directory {str(out)!r} is in use by process 4242 (another domino "
                                       f"command is writing it); wait for it to finish, or stop it and rerun")
        with pytest.raises(RunDirError, match="in use by process 4242"):
            with runs.locked(out):
                pass
    finally:
        os.close(fd)
    after = snapshot(out)
    assert after.pop(".lock") and after == before  # nothing written
    res = run("train", "--out", out, "--no-progress")  # the lock is free again
    assert res.exit_code == 0 and "all 3 iterations already complete" in res.stderr, res.output
    assert not (out / ".lock").exists()  # removed by its last holder


def test_the_lock_of_a_killed_process_is_free_again(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    code = ("import sys, time; from domino import runs\n"
            "with runs.locked(sys.argv[1]):\n    print('locked', flush=True); time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(d)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(RunDirError, match=f"in use by process {proc.pid} "):
            with runs.locked(d):
                pass
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert (d / ".lock").read_text().strip() == str(proc.pid)  # a stale file: no flock behind it
    with runs.locked(d):
        assert (d / ".lock").read_text().strip() == str(os.getpid())
        with runs.locked(d):  # re-entrant within a process
            pass


# ---- strict metrics ------------------------------------------------------------------------------------------------
def test_a_garbled_middle_line_is_an_error_naming_it_and_nothing_deletes_lines(copy, tmp_path):
    out = copy()
    path = out / "metrics.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    lines[1] = lines[1][: len(lines[1]) // 2] + "\n"  # iteration 1's line cut in half, iteration 2 intact after it
    path.write_text("".join(lines))
    before = snapshot(out)
    want = f"error: corrupt {path}, line 2: not JSON"
    for res in (run("train", "--out", out, "--no-progress"), run("train", "--out", out, "--no-progress", "--set", "iterations=4"),
                run("report", tmp_path)):
        assert error_line(res).startswith(want), res.stderr
    assert snapshot(out) == before  # the rerun left every file byte-identical
    with pytest.raises(RunDirError, match="line 2: not JSON"):
        read_metrics(out)


@pytest.mark.parametrize("text, why", [
    ("garbage\n", "line 1: not JSON"),
    ('[1, 2]\n', "line 1: a JSON list, not an object"),
    ('{"iteration": 0}\n{"iteration": 0}\n', "line 2: iteration 0, expected 1"),  # two writers interleaved
    ('{"iteration": 0}\n\n{"iteration": 1}\n', "line 2: not JSON"),
    ('{"test_return": 1.0}\n', "line 1: no integer 'iteration'"),
])
def test_every_malformed_line_is_an_error(tmp_path, text, why):
    (tmp_path / "metrics.jsonl").write_text(text)
    with pytest.raises(RunDirError, match=why):
        read_metrics(tmp_path)


def test_a_torn_last_line_is_not_a_record_and_a_last_line_without_newline_is(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"iteration": 0}\n{"iteration": 1, "test_ret')  # a kill in the middle of the last append
    assert read_metrics(tmp_path) == [{"iteration": 0}]
    m = runs.scan_metrics(tmp_path)
    assert m.torn and m.valid_bytes == len('{"iteration": 0}\n')
    path.write_text('{"iteration": 0}\n{"iteration": 1}')  # hand-written, no final newline: still a record
    assert read_metrics(tmp_path) == [{"iteration": 0}, {"iteration": 1}]


def test_report_refuses_a_garbled_first_line_instead_of_finding_no_runs(copy, tmp_path):
    out = copy()
    path = out / "metrics.jsonl"
    path.write_text("{oops\n" + "".join(path.read_text().splitlines(keepends=True)[1:]))
    assert error_line(run("report", tmp_path)).startswith(f"error: corrupt {path}, line 1: not JSON")


# ---- resume or refuse ------------------------------------------------------------------------------------------
def test_a_deleted_checkpoint_is_an_error_and_restart_starts_over(copy, finished):
    out = copy()
    (out / "checkpoint.pt").unlink()
    before = snapshot(out)
    line = error_line(run("train", "--out", out, "--no-progress", "--set", "iterations=4"))
    assert line == (f"error: {out / 'checkpoint.pt'} is missing but {out / 'metrics.jsonl'} holds 3 completed "
                    f"iteration(s); the run cannot continue without it: rerun with --restart to delete the run's "
                    f"buffer, metrics and checkpoint and start over")
    assert snapshot(out) == before  # buffer, metrics and config.yaml all kept
    res = run("train", "--out", out, "--no-progress", "--restart")
    assert res.exit_code == 0, res.output
    assert "--restart: deleted its buffer, metrics, checkpoint and TensorBoard events; starting over" in res.stderr
    assert strip(read_metrics(out)) == strip(read_metrics(finished))  # the same seeds: the same run again
    assert (out / "checkpoint.pt").exists()


def test_metrics_lines_beyond_the_checkpoint_are_refused_not_deleted(copy):
    out = copy()
    path = out / "metrics.jsonl"
    path.write_text(path.read_text() + json.dumps({"iteration": 3}) + "\n")  # a line no checkpoint covers
    before = snapshot(out)
    line = error_line(run("train", "--out", out, "--no-progress", "--set", "iterations=5"))
    assert "holds 4 iteration(s) but" in line and "is of iteration 2" in line
    assert snapshot(out) == before


def test_a_complete_results_tree_is_finished_for_train_sweep_and_report(finished, tmp_path):
    """A committed results tree keeps only config.yaml and metrics.jsonl: complete, never an error."""
    from domino.experiments.sweep import Trial, is_complete

    tree = tmp_path / "results" / "pendulum-m-l" / "vanilla-smoke-s0"
    tree.mkdir(parents=True)
    for name in ("config.yaml", "metrics.jsonl"):
        shutil.copy(finished / name, tree / name)
    before = snapshot(tree)
    res = run("train", "--out", tree, "--no-progress")
    assert res.exit_code == 0 and f"{tree}: all 3 iterations already complete" in res.stderr, res.output
    assert res.stdout.startswith(f"{tree}: iteration 2, test_return ")
    assert snapshot(tree) == before  # nothing written, nothing deleted
    assert is_complete(Trial("pendulum-m-l/vanilla-smoke-s0", runs.load_run_config(tree), tree))
    res = run("report", tmp_path / "results", "--out", tmp_path / "report")
    assert res.exit_code == 0 and "| vanilla | 1 |" in res.stdout, res.output
    # more iterations need the checkpoint: refused, the tree unchanged
    assert "checkpoint.pt is missing" in error_line(run("train", "--out", tree, "--no-progress", "--set", "iterations=4"))
    assert snapshot(tree) == before


# ---- config.yaml only after the work it describes ------------------------------------------------------------------
def _iterations(run_dir: Path) -> int:
    import yaml

    return yaml.safe_load((run_dir / "config.yaml").read_text())["iterations"]


def test_a_failed_extend_leaves_config_yaml_unchanged(copy, monkeypatch):
    out = copy()
    config = (out / "config.yaml").read_bytes()
    # a buffer that does not match the checkpoint
    episode = sorted((out / "buffer").iterdir())[-1]
    data = episode.read_bytes()
    episode.unlink()
    assert "holds 5 episodes, the checkpoint expects 6" in error_line(
        run("train", "--out", out, "--no-progress", "--set", "iterations=5"))
    assert (out / "config.yaml").read_bytes() == config
    episode.write_bytes(data)
    # the first new iteration fails (a NaN loss): nothing ran to completion, config.yaml still says 3
    import domino.training.terms as terms_mod

    real = terms_mod.gaussian_nll
    monkeypatch.setattr(terms_mod, "gaussian_nll", lambda *a, **k: real(*a, **k) * float("nan"))
    res = run("train", "--out", out, "--no-progress", "--set", "iterations=5")
    assert res.exit_code == 2 and "error: loss_pred is nan" in res.stderr.splitlines()[-1], res.output
    assert (out / "config.yaml").read_bytes() == config and len(read_metrics(out)) == 3
    monkeypatch.setattr(terms_mod, "gaussian_nll", real)
    # fewer iterations than done: an error, nothing changed
    before = snapshot(out)
    assert error_line(run("train", "--out", out, "--no-progress", "--set", "iterations=2")) == (
        f"error: iterations=2 is fewer than run directory {str(out)!r} already has (3, 3 completed); a run is never "
        f"shortened: give iterations >= 3, or another --out")
    assert error_line(run(*ARGS, "--out", out, "--set", "iterations=1")).startswith("error: iterations=1 is fewer than")
    assert snapshot(out) == before
    # a working extend rewrites it, once its first new iteration is done
    res = run("train", "--out", out, "--no-progress", "--set", "iterations=4")
    assert res.exit_code == 0, res.output
    assert _iterations(out) == 4 and len(read_metrics(out)) == 4


def test_a_corrupt_checkpoint_on_extend_leaves_config_yaml_unchanged(copy):
    out = copy()
    config = (out / "config.yaml").read_bytes()
    (out / "checkpoint.pt").write_bytes(b"garbage")
    assert error_line(run("train", "--out", out, "--no-progress", "--set", "iterations=5")).startswith(
        f"error: corrupt checkpoint {out / 'checkpoint.pt'}")
    assert (out / "config.yaml").read_bytes() == config


def test_a_foreign_checkpoint_names_the_problem(copy, tmp_path):
    out = copy()
    other = tmp_path / "other"
    assert run("train", "--env", "pendulum-m-l", "--method", "domino", "--preset", "smoke", "--no-progress", *SETS,
               "--set", "iterations=1", "--out", other).exit_code == 0
    shutil.copy(other / "checkpoint.pt", out / "checkpoint.pt")
    line = error_line(run("train", "--out", out, "--no-progress", "--set", "iterations=4"))
    assert line.startswith(f"error: checkpoint {out / 'checkpoint.pt'} does not fit this run's config") and "--restart" in line
    assert "Trainer.load" not in line
    for res in (run("evaluate", out, "--episodes", "1"), run("visualize", out, "--no-tsne")):
        assert error_line(res).startswith(f"error: checkpoint {out / 'checkpoint.pt'} does not fit this run's config")


# ---- bad input is refused before anything is written ----------------------------------------------------------
@pytest.mark.parametrize("seed, needle", [("-1", "--seed must be in [0, 2147483647], got -1"),
                                          (str(2**31), "--seed must be in [0, 2147483647], got 2147483648"),
                                          (str(2**64), "--seed must be in [0, 2147483647]")])
def test_a_bad_seed_writes_nothing(tmp_path, seed, needle):
    for command in (ARGS, ["train-ppo", "--env", "pendulum-m-l", "--preset", "smoke"],
                    ["baseline", "--agent", "random", "--env", "pendulum-m-l", "--preset", "smoke"]):
        out = tmp_path / "r"
        assert needle in error_line(run(*command, "--seed", seed, "--out", out))
        assert not out.exists()
    res = run(*ARGS, "--seed", "1.5", "--out", tmp_path / "r")  # click's own usage error
    assert res.exit_code == 2 and not (tmp_path / "r").exists()


def test_wrong_types_name_their_key_in_every_config_source(copy, tmp_path):
    # --set
    assert error_line(run(*ARGS, "--out", tmp_path / "a", "--set", "model.lr=abc")) == \
        "error: model.lr: expected a float, got 'abc'"
    assert error_line(run(*ARGS, "--out", tmp_path / "a", "--set", "collect.episodes=2.5")) == \
        "error: collect.episodes: expected an integer, got 2.5"
    assert error_line(run("train", "--out", copy("b"), "--no-progress", "--set", "iterations=abc")) == \
        "error: iterations: expected an integer, got 'abc'"
    assert not (tmp_path / "a").exists()
    # a saved config.yaml
    out = copy("c")
    path = out / "config.yaml"
    for old, new, want in (("iterations: 3", "iterations: abc", "iterations: expected an integer, got 'abc'"),
                           ("  lr: 0.0001", "  lr: fast", "model.lr: expected a float, got 'fast'"),
                           ("  horizon: 5", "  horizon: [1]", "planner.horizon: expected an integer, got [1]")):
        text = path.read_text()
        assert old in text, old
        path.write_text(text.replace(old, new))
        for res in (run("train", "--out", out, "--no-progress"), run("evaluate", out)):
            assert error_line(res) == f"error: corrupt {path}: {want}"
        path.write_text(text)
    # a sweep YAML
    for body, want in (("envs: pendulum-m-l\nmethods: vanilla\nset: {iterations: abc}\n", "iterations: expected an integer, got 'abc'"),
                       ("envs: 5\nmethods: vanilla\n", "envs in sweep config"),
                       ("envs: pendulum-m-l\nmethods: vanilla\nseeds: 1.5\n", "seeds in sweep config"),
                       ("envs: pendulum-m-l\nmethods: vanilla\nout: 5\n", "out in sweep config")):
        spec = tmp_path / "sweep.yaml"
        spec.write_text(body)
        assert want in error_line(run("sweep", "--config", spec, "--out", tmp_path / "sw"))
    assert not (tmp_path / "sw").exists()


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="this machine has a CUDA GPU")
def test_an_unavailable_device_is_refused_up_front(copy, tmp_path):
    want = "error: device='cuda' is not available on this machine (torch sees no CUDA GPU); use device=cpu"
    assert error_line(run(*ARGS, "--out", tmp_path / "a", "--set", "device=cuda")) == want
    assert error_line(run("train-ppo", "--env", "pendulum-m-l", "--preset", "smoke", "--out", tmp_path / "a",
                          "--set", "device=cuda")) == want
    assert error_line(run("baseline", "--agent", "oracle", "--env", "pendulum-m-l", "--out", tmp_path / "a",
                          "--set", "device=cuda")) == want
    assert not (tmp_path / "a").exists()
    out = copy()
    path = out / "config.yaml"
    path.write_text(path.read_text().replace("device: cpu", "device: cuda"))  # made on a GPU machine
    assert error_line(run("evaluate", out)) == want
    assert error_line(run("train", "--out", out, "--no-progress", "--set", "iterations=4")) == want


def test_sigterm_prints_how_to_resume_and_exits_143(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "domino.cli", "train", "--env", "pendulum-m-l", "--method",
                             "vanilla", "--preset", "fast", "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.time() + 60
    while not (out / "config.yaml").exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)  # inside iteration 0's collection
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "interrupted; rerun the same command to resume" and "Traceback" not in err
    assert not (out / ".lock").exists()


def test_the_config_checks_are_shared(tmp_path):
    with pytest.raises(C.ConfigError, match="seed must be in"):
        C.build_config("pendulum-m-l", "vanilla", "smoke", -3)
    from domino.training import ppo

    with pytest.raises(C.ConfigError, match="seed must be in"):
        ppo.build_ppo_config("pendulum-m-l", "smoke", 2**31)
    with pytest.raises(C.ConfigError, match="lr: expected a float, got 'x'"):
        ppo.build_ppo_config("pendulum-m-l", "smoke", 0, {"lr": "x"})
    assert C.canonical_agent("ORACLE") == "oracle"
    with pytest.raises(C.ConfigError, match="did you mean 'random'"):
        C.canonical_agent("randm")


def test_train_ppo_follows_the_same_contract(tmp_path):
    """PPO run directories: a second writer refused, a deleted checkpoint refused (--restart starts over), a
    shrink refused, an extend rewriting config.yaml only once its first new iteration is done."""
    out = tmp_path / "ppo"
    base = ["train-ppo", "--env", "pendulum-m-l", "--preset", "smoke", "--no-progress", "--out", out]
    res = run(*base)
    assert res.exit_code == 0, res.output
    first = read_metrics(out)
    assert len(first) == 2
    with runs.locked(out):  # held by this process: the CLI in this process re-enters; another process would not
        pass
    fd = os.open(out / ".lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.write(fd, b"777\n")
        assert "is in use by process 777" in error_line(run("train-ppo", "--out", out, "--no-progress", "--steps", "600"))
    finally:
        os.close(fd)
    config = (out / "config.yaml").read_bytes()
    assert "fewer than run directory" in error_line(run("train-ppo", "--out", out, "--no-progress", "--steps", "200"))
    (out / "checkpoint.pt").unlink()
    assert "checkpoint.pt is missing" in error_line(run("train-ppo", "--out", out, "--no-progress", "--steps", "600"))
    assert (out / "config.yaml").read_bytes() == config and read_metrics(out) == first
    res = run("train-ppo", "--out", out, "--no-progress", "--restart")
    assert res.exit_code == 0, res.output
    from domino.training.ppo import TIMING_KEYS

    def untimed(records):
        return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in records]

    assert untimed(read_metrics(out)) == untimed(first)  # the same seeds: the same run again
    res = run("train-ppo", "--out", out, "--no-progress", "--steps", "600")
    assert res.exit_code == 0, res.output
    import yaml

    assert yaml.safe_load((out / "config.yaml").read_text())["total_steps"] == 600 and len(read_metrics(out)) == 3
