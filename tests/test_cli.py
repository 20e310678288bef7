"""The `domino` command: envs listing and one clear error line for bad input."""

import json

import pytest
from typer.testing import CliRunner

from domino.cli import app
from domino.envs import ENV_IDS

runner = CliRunner()


def run(*args):
    return runner.invoke(app, list(args))


def test_envs_json_lists_every_env_with_splits():
    res = run("envs", "--json")
    assert res.exit_code == 0
    rows = json.loads(res.stdout)
    assert [r["id"] for r in rows] == list(ENV_IDS) and len(rows) == 8
    pend = next(r for r in rows if r["id"] == "domino/Pendulum-m-l-v0")
    assert (pend["obs_dim"], pend["act_dim"], pend["max_episode_steps"]) == (3, 1, 200)
    assert pend["splits"]["test"]["mass"] == [0.5, 0.7, 1.3, 1.5]
    table = run("envs")
    assert table.exit_code == 0 and "SlimHumanoid" in table.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        (["train", "--env", "nope", "--method", "domino"], "unknown env 'nope'; valid ids"),
        (["train", "--env", "pendulum-m-l", "--method", "nope"], "valid methods"),
        (["train", "--env", "pendulum-m-l", "--method", "domino", "--preset", "nope"], "valid presets"),
        (["train", "--env", "pendulum-m-l", "--method", "domino", "--set", "planner.horizon"], "malformed --set"),
        (["train", "--env", "pendulum-m-l", "--method", "domino", "--set", "model.num_contexts=0"], "num_contexts"),
        (["train", "--env", "pendulum-m-l"], "--env and --method are required"),
        (["evaluate", "/nonexistent/run"], "does not exist"),
        (["evaluate", "."], "not a run directory"),
        (["bench", "--only", "nope"], "valid: envs, planning"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(args, needle):
    res = runner.invoke(app, args)
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], res.stderr
    assert "Traceback" not in res.output


def test_train_then_evaluate_json(tmp_path):
    out = tmp_path / "run"
    res = run("train", "--env", "pendulum-m-l", "--method", "vanilla", "--preset", "smoke", "--out", str(out),
              "--no-progress", "--set", "iterations=1", "--set", "collect.episode_length=10",
              "--set", "eval.episode_length=10")
    assert res.exit_code == 0, res.output
    res = run("evaluate", str(out), "--episodes", "1", "--json")
    assert res.exit_code == 0, res.output
    result = json.loads(res.stdout)
    assert result["iteration"] == 0 and len(result["return_by_setting"]) == 4
    assert all(-16.3 * 10 <= v <= 0 for v in result["return_by_setting"].values())
    res = run("report", str(tmp_path))
    assert res.exit_code == 0, res.output
    assert "| vanilla | 1 |" in res.stdout and (tmp_path / "results.md").exists()
    assert (tmp_path / "domino_Pendulum-m-l-v0_learning_curves.png").stat().st_size > 10_000
    res = run("report", str(tmp_path / "run" / "buffer"))
    assert res.exit_code == 2 and "no run directories" in res.stderr
    # a run directory from another config is refused with one line
    res = run("train", "--env", "pendulum-m-l", "--method", "vanilla", "--preset", "smoke", "--out", str(out),
              "--no-progress", "--set", "iterations=1")
    assert res.exit_code == 2 and "another config" in res.stderr
