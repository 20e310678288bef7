"""The `domino` command: envs listing and one clear error line for bad input."""

import inspect
import json

import pytest
from typer.testing import CliRunner

from domino.cli import app, sweep, train, train_ppo
from domino.envs import ENV_IDS
from domino.presets import list_ppo_presets, list_presets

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
    result = json.loads(res.stdout)  # strict JSON: a NaN instrument (no context) is null
    assert result["iteration"] == 0 and len(result["return_by_setting"]) == 4
    assert result["instruments"]["plan_starts"] == 4 and result["instruments"]["context_within_share"] is None
    assert all(-16.3 * 10 <= v <= 0 for v in result["return_by_setting"].values())
    res = run("evaluate", str(out), "--episodes", "1", "--set", "planner.horizon=7")
    assert res.exit_code == 0 and "1 episode(s) per setting, planner.horizon=7)" in res.stdout, res.output
    assert "  plans: imagined " in res.stdout and "context within" not in res.stdout  # vanilla: no context
    res = run("evaluate", str(out), "--set", "model.lr=0.1")
    assert res.exit_code == 2 and res.stderr.startswith("error: cannot override model.lr at evaluation"), res.output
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


# ---- issue 10: corrupt run directories, NaN losses, resuming with --out alone, demo, report (exact lines) ----------
SMOKE = ["--preset", "smoke", "--no-progress", "--set", "collect.episode_length=10", "--set", "eval.episode_length=5"]


def _train(out, *extra, method="vanilla"):
    return run("train", "--env", "pendulum-m-l", "--method", method, "--out", str(out), *SMOKE, *extra)


def _error_line(res) -> str:
    """The one stderr line of a refused command (exit status 2, no traceback)."""
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    return lines[0]


@pytest.fixture()
def finished_run(tmp_path):
    out = tmp_path / "run"
    res = _train(out, "--set", "iterations=1")
    assert res.exit_code == 0, res.output
    return out


def test_corrupt_config_yaml_is_one_error_line(finished_run):
    path = finished_run / "config.yaml"
    for text, detail in (("just a string\n", "not a mapping"), ("{{{ not yaml\n", "while parsing a flow mapping"), ("", "not a mapping")):
        path.write_text(text)
        want = f"error: corrupt {path}: {detail}"
        assert _error_line(run("train", "--out", str(finished_run), "--no-progress")) == want  # resume with the saved config
        assert _error_line(_train(finished_run, "--set", "iterations=1")) == want  # the same, with a full command line
        assert _error_line(run("evaluate", str(finished_run))) == want


def test_truncated_checkpoint_is_one_error_line_and_leaves_the_run_alone(finished_run):
    import re

    path = finished_run / "checkpoint.pt"
    data = path.read_bytes()
    metrics = (finished_run / "metrics.jsonl").read_text()
    buffer = sorted(p.name for p in (finished_run / "buffer").iterdir())
    for cut in (len(data) // 2, 0):
        path.write_bytes(data[:cut])
        want = re.compile(rf"error: corrupt checkpoint {re.escape(str(path))}: \w+(Error|Exception): \S.*")
        for res in (run("train", "--out", str(finished_run), "--no-progress", "--set", "iterations=2"),
                    run("evaluate", str(finished_run))):
            assert want.fullmatch(_error_line(res)), res.stderr
    assert (finished_run / "metrics.jsonl").read_text() == metrics  # a refused resume writes nothing
    assert sorted(p.name for p in (finished_run / "buffer").iterdir()) == buffer


def test_nan_loss_is_one_error_line_then_a_clean_rerun(tmp_path, monkeypatch):
    import domino.training.terms as terms_mod
    from domino import config as C
    from domino.runs import read_metrics
    from domino.training.loop import train

    real = terms_mod.gaussian_nll
    monkeypatch.setattr(terms_mod, "gaussian_nll", lambda *a, **k: real(*a, **k) * float("nan"))  # a NaN in L_pred
    out = tmp_path / "run"
    assert _error_line(_train(out, "--set", "iterations=2")) == (
        "error: loss_pred is nan at epoch 1 of training call 1 (method vanilla, lr 0.0001); "
        "lower model.lr or check the data for inf/nan")
    assert not (out / "checkpoint.pt").exists() and read_metrics(out) == []  # iteration 0 never completed
    monkeypatch.setattr(terms_mod, "gaussian_nll", real)
    res = run("train", "--out", str(out), "--no-progress")  # the saved config, iteration 0 redone from scratch
    assert res.exit_code == 0, res.output
    ref = train(C.build_config("pendulum-m-l", "vanilla", "smoke", 0, C.parse_overrides(
        ["iterations=2", "collect.episode_length=10", "eval.episode_length=5"])), tmp_path / "ref", progress=False,
        log=lambda m: None)
    from domino.training.loop import TIMING_KEYS as timing
    assert [{k: v for k, v in r.items() if k not in timing} for r in read_metrics(out)] == \
        [{k: v for k, v in r.items() if k not in timing} for r in json.loads(json.dumps(ref))]


def test_huge_learning_rate_gives_the_nan_error(tmp_path):
    """No injection: lr 1e30 blows the weights up within the first iteration (nan from epoch 2 here)."""
    import re

    line = _error_line(_train(tmp_path / "run", "--set", "iterations=1", "--set", "model.lr=1e30"))
    assert re.fullmatch(r"error: loss_\w+ is (nan|inf|-inf) at epoch \d+ of training call 1 \(method vanilla, lr 1e\+30\); "
                        r"lower model\.lr or check the data for inf/nan", line), line


def test_out_alone_resumes_extends_and_refuses_other_values(tmp_path, finished_run):
    from domino.runs import read_metrics

    out = finished_run  # 1 iteration, 10-step collection and 5-step evaluation episodes (not the preset's)
    res = run("train", "--out", str(out), "--no-progress")
    assert res.exit_code == 0 and f"{out}: all 1 iterations already complete" in res.stderr
    assert res.stdout.startswith(f"{out}: iteration 0, test_return ")
    res = run("train", "--out", str(out), "--no-progress", "--set", "iterations=2")  # extends with the saved config
    assert res.exit_code == 0, res.output
    assert f"{out}: resuming after iteration 0 (2 episodes in the buffer)" in res.stderr
    records = read_metrics(out)
    assert [r["iteration"] for r in records] == [0, 1] and records[-1]["env_steps"] == 2 * 2 * 10
    assert all(len(r["test_return_by_setting"]) == 4 for r in records)
    assert _error_line(run("train", "--out", str(out), "--set", "model.lr=0.5")) == (
        "error: --set model.lr cannot change an existing run (only iterations can); start a new run directory for other values")
    (tmp_path / "empty").mkdir()
    assert _error_line(run("train", "--out", str(tmp_path / "empty"))) == (
        "error: --env and --method are required (or --out of an existing run directory to resume)")


def test_demo_smoke_through_the_cli(tmp_path):
    out = tmp_path / "demo"
    res = run("demo", "--preset", "smoke", "--methods", "vanilla", "--out", str(out))
    assert res.exit_code == 0, res.output
    d = out / "pendulum-m-l"
    assert res.stdout.rstrip().splitlines()[-1] == (
        f"table: {d / 'results.md'}; learning curves: {d / 'learning_curves.png'} (and learning_curves.png in each run directory)")
    text = (d / "results.md").read_text()
    assert text.startswith("# pendulum-m-l: vanilla with oracle and random rows (preset smoke, seed 0)")
    for row in ("| oracle ceiling: best of 3 seeds per setting | 3 | – |", "| random | 1 | – |", "| vanilla | 1 | 1 |",
                "- test IQM over the 4 test settings (the robust statistic): vanilla "):
        assert row in text and row in res.stdout
    from domino.runs import read_metrics

    assert [len(read_metrics(d / name)) for name in ("vanilla-smoke-s0", "oracle-smoke-s0", "oracle-smoke-s1",
                                                      "oracle-smoke-s2", "random-smoke-s0")] == [2, 1, 1, 1, 1]
    assert _error_line(run("demo", "--preset", "smoke", "--methods", "nope", "--out", str(out))).startswith(
        "error: unknown method 'nope'")


def _fixture_run(root, method: str, seed: int, by_setting: list[dict], train: list[float], pred=None):
    """A hand-written run directory (config from build_config, one metrics line per iteration)."""
    import yaml

    from domino import config as C

    d = root / "pendulum-m-l" / f"{method}-demo-s{seed}"
    d.mkdir(parents=True)
    (d / "config.yaml").write_text(yaml.safe_dump(C.to_dict(C.build_config("pendulum-m-l", method, "demo", seed)), sort_keys=False))
    lines = []
    for it, (bs, tr) in enumerate(zip(by_setting, train)):
        lines.append(json.dumps({
            "iteration": it, "env_steps": 100 * (it + 1), "episodes": 4 * (it + 1), "wall_s": 1.0, "collect_return": -1500.0,
            "train_return": tr, "test_return": sum(bs.values()) / len(bs), "test_return_by_setting": bs,
            "pred_error_test": None if pred is None else pred[it], "collect_s": 0.0, "train_s": 0.0, "eval_s": 1.0,
            "plan_ms_per_step": None, "eval_plan_ms_per_step": 1.0}))
    (d / "metrics.jsonl").write_text("\n".join(lines) + "\n")


def test_report_two_seeds_mean_std_by_hand(tmp_path):
    s1, s2 = "mass=0.5,length=0.5", "mass=1.5,length=1.5"
    _fixture_run(tmp_path, "oracle", 0, [{s1: -100.0, s2: -300.0}], [-200.0])
    _fixture_run(tmp_path, "random", 0, [{s1: -1100.0, s2: -1300.0}], [-1200.0])
    _fixture_run(tmp_path, "vanilla", 0, [{s1: -1000.0, s2: -1000.0}, {s1: -600.0, s2: -800.0}], [-1100.0, -650.0], [0.3, 0.2])
    _fixture_run(tmp_path, "vanilla", 1, [{s1: -1200.0, s2: -1000.0}, {s1: -300.0, s2: -500.0}], [-1300.0, -350.0], [0.5, 0.1])
    res = run("report", str(tmp_path))
    assert res.exit_code == 0, res.output
    assert res.stdout.rstrip("\n") == (tmp_path / "results.md").read_text().rstrip("\n")
    # last iteration: test returns -700 (seed 0), -400 (seed 1) -> -550 ± 150 (population std); scores
    # (R - R_random) / (R_oracle - R_random) per setting: (0.5, 0.5), (0.8, 0.8) -> mean 0.65, IQM 0.65, the
    # bootstrap over 2 seeds spans [0.5, 0.8]; train -650, -350 -> -500 ± 150, scores 0.55, 0.85 -> 0.70 [0.55, 0.85]
    assert "| vanilla | 2 | 1 | -550.0 ± 150.0 | 0.65 [0.50, 0.80] | 0.65 [0.50, 0.80] | -500.0 ± 150.0 | 0.70 [0.55, 0.85] |" \
        in res.stdout.splitlines()
    lines = res.stdout.splitlines()
    assert f"| {s1} | -100.0 ± 0.0 | -1100.0 ± 0.0 | -450.0 ± 150.0 (0.65) |" in lines
    assert f"| {s2} | -300.0 ± 0.0 | -1300.0 ± 0.0 | -650.0 ± 150.0 (0.65) |" in lines
    assert "| vanilla | 2 | -1050.0 ± 50.0 | -550.0 ± 150.0 |" in lines  # per iteration: (-1000, -1100), (-700, -400)
    assert "One-step prediction error on test-split episodes (mean over seeds), each row's last iteration: vanilla 0.15" in lines


# ---- issue 11: what a newcomer trips over --------------------------------------------------------------------------
def test_near_misses_get_a_did_you_mean_and_names_are_case_insensitive(tmp_path):
    line = _error_line(run("train", "--env", "pendlum-m-l", "--method", "domino"))
    assert line.startswith("error: unknown env 'pendlum-m-l'; did you mean 'pendulum-m-l'?")
    line = _error_line(run("train", "--env", "pendulum-m-l", "--method", "DOMNO"))
    assert line.startswith("error: unknown method 'DOMNO'; did you mean 'domino'?")
    res = _train(tmp_path / "r", "--set", "iterations=1", method="VanIlla")
    assert res.exit_code == 0, res.output
    assert "method: vanilla" in (tmp_path / "r" / "config.yaml").read_text()


def test_config_mismatch_lists_every_difference_and_the_presets(finished_run):
    line = _error_line(run("train", "--env", "pendulum-m-l", "--method", "vanilla", "--out", str(finished_run),
                           "--preset", "fast", "--no-progress", "--set", "iterations=1"))
    assert "saved preset 'smoke', requested 'fast'" in line
    n = int(line.split(" difference(s)")[0].rsplit(" ", 1)[1])
    assert n >= 10 and line.count(" vs ") == n + 1  # "saved vs requested:" + one "a vs b" per difference
    for key in ("planner.population: 16 vs 64", "model.hidden_size: 32 vs 64", "preset: 'smoke' vs 'fast'"):
        assert key in line


def test_evaluate_on_a_file_says_it_is_not_a_directory(tmp_path):
    f = tmp_path / "metrics.jsonl"
    f.write_text("{}\n")
    assert _error_line(run("evaluate", str(f))) == f"error: {str(f)!r} is a file, not a run directory"


def test_preset_helps_name_every_preset_file():
    """The preset helps list the preset files: train --preset the loop's, train-ppo --preset and sweep --ppo-preset PPO's."""
    loop_help = inspect.signature(train).parameters["preset"].default.help
    assert set(loop_help.split(":")[0].replace(" or ", ", ").split(", ")) == set(list_presets())
    assert {"paper", "mujoco", "reference-code", "smoke"} <= set(list_presets())
    for command in (train_ppo, sweep):
        option = "preset" if command is train_ppo else "ppo_preset"
        text = inspect.signature(command).parameters[option].default.help
        listed = text.split(": ", 1)[1].split(" (")[0].rstrip(".")
        assert set(listed.replace(" or ", ", ").split(", ")) == set(list_ppo_presets()) == {"fast", "paper", "smoke"}


def test_envs_table_lists_every_split_of_every_env():
    res = run("envs")
    assert res.exit_code == 0
    header = next(line for line in res.stdout.splitlines() if "confounder" in line)
    for split in ("train", "test", "train-appendix", "test-appendix"):
        assert f" {split} " in header


def test_ctrl_c_prints_how_to_resume_and_exits_130(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "domino.cli", "train", "--env", "pendulum-m-l", "--method",
                             "vanilla", "--preset", "fast", "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not (out / "config.yaml").exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)  # inside iteration 0's collection
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1] == "interrupted; rerun the same command to resume" and "Traceback" not in err


def test_progress_without_a_terminal_is_plain_lines_with_an_estimate(tmp_path):
    res = run("train", "--env", "pendulum-m-l", "--method", "vanilla", "--preset", "smoke", "--out", str(tmp_path / "r"),
              "--set", "collect.episode_length=10", "--set", "eval.episode_length=5")
    assert res.exit_code == 0, res.output
    lines = res.stderr.splitlines()
    for it in (0, 1):  # one line per phase and per iteration, iterations numbered from 0
        for phase, unit in (("collect", "env steps"), ("train", "epochs"), ("evaluate", "env steps")):
            assert sum(line.startswith(f"iteration {it} {phase}: ") and unit in line for line in lines) == 1, lines
        assert sum(line.startswith(f"iteration {it} (of 0-1) done: test_return") for line in lines) == 1
    # the estimate comes after the first planned control steps (iteration 1: iteration 0 acts at random)
    estimate = [line for line in lines if line.startswith("planning: ")]
    assert len(estimate) == 1 and "ms per env step -> about" in estimate[0] and "min of planning per iteration" in estimate[0]
    assert not any("━" in line for line in lines)  # no progress-bar glyphs in a log


# ---- issue 22: every malformed invocation of every command is one error line, exit 2, nothing written -----------
def _tree(root) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


MALFORMED = [
    (["train", "--env", "pendulum-m-l", "--method", "vanilla", "--set", "model.lr=abc"], "error: model.lr: expected a float, got 'abc'"),
    (["train", "--env", "pendulum-m-l", "--method", "vanilla", "--set", "iterations=[1]"], "error: iterations: expected an integer, got [1]"),
    (["train", "--env", "pendulum-m-l", "--method", "vanilla", "--seed", "-5"], "error: --seed must be in [0, 2147483647], got -5"),
    (["train", "--env", "pendulum-m-l", "--method", "vanilla", "--out", ""], "error: --out is empty; give a directory"),
    (["baseline", "--agent", "oracel", "--env", "pendulum-m-l"], "did you mean 'oracle'?"),
    (["baseline", "--agent", "random", "--env", "nope"], "unknown env 'nope'"),
    (["baseline", "--agent", "random", "--env", "pendulum-m-l", "--seed", str(2**33)], "--seed must be in"),
    (["evaluate", "/nonexistent/run", "--episodes", "0"], "does not exist"),
    (["report", "/nonexistent/root"], "report root '/nonexistent/root' does not exist"),
    (["visualize", "/nonexistent/run"], "does not exist"),
    (["theory", "--values", "a,b"], "malformed --values 'a,b'"),
    (["theory", "--max-k", "1"], "--max-k must be >= 2, got 1"),
    (["theory", "--out", ""], "error: --out is empty"),
    (["modelbench", "--env", "pendulum-m-l", "--methods", "nope"], "unknown method 'nope'"),
    (["modelbench", "--env", "pendulum-m-l", "--methods", ""], "no method given"),
    (["modelbench", "--env", "pendulum-m-l", "--seeds", "0,5-2"], "malformed --seeds '0,5-2'"),
    (["modelbench", "--env", "pendulum-m-l", "--seeds", "-1"], "seeds are >= 0"),
    (["modelbench", "--env", "pendulum-m-l", "--jobs", "0"], "--jobs must be >= 1"),
    (["modelbench", "--env", "pendulum-m-l", "--preset", "smoke", "--episode-length", "20"],
     "--episode-length 20 is too short for the 30-step errors"),
    (["demo", "--methods", ""], "error: --methods '' names no method"),
    (["demo", "--methods", "nope"], "unknown method 'nope'"),
    (["demo", "--env", "nope"], "unknown env 'nope'"),
    (["sweep", "--envs", "pendulum-m-l", "--methods", "vanilla", "--seeds", "0,5-2"], "invalid seeds '0,5-2'"),
    (["sweep", "--envs", "pendulum-m-l", "--methods", "vanilla", "--set", "model.lr=abc"], "model.lr: expected a float"),
    (["sweep", "--envs", "pendulum-m-l", "--methods", "vanilla", "--out", ""], "error: --out is empty"),
    (["train-ppo", "--env", "nope"], "unknown env 'nope'"),
    (["train-ppo", "--env", "pendulum-m-l", "--set", "lr=abc"], "error: lr: expected a float, got 'abc'"),
    (["train-ppo", "--env", "pendulum-m-l", "--seed", "-1"], "--seed must be in"),
    (["bench", "--only", "nope"], "valid: envs, planning"),
]


@pytest.mark.parametrize("args, needle", MALFORMED, ids=[" ".join(a)[:60] for a, _ in MALFORMED])
def test_malformed_invocations_of_every_command(args, needle, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # default output directories land here, if anything were written
    (tmp_path / "keep.txt").write_text("x")
    before = _tree(tmp_path)
    line = _error_line(run(*args))
    assert line.startswith("error: ") and needle in line, line
    assert _tree(tmp_path) == before


def test_case_insensitive_names_in_every_command():
    from domino.experiments.modelbench import parse_methods

    assert parse_methods("DOMINO,Vanilla") == ["domino", "vanilla"]
    from domino import config as C

    assert C.canonical_agent(" Random ") == "random"


OUT_COMMANDS = {
    "train": ["train", "--env", "pendulum-m-l", "--method", "vanilla", "--preset", "smoke"],
    "baseline": ["baseline", "--agent", "random", "--env", "pendulum-m-l", "--preset", "smoke"],
    "train-ppo": ["train-ppo", "--env", "pendulum-m-l", "--preset", "smoke"],
    "sweep": ["sweep", "--envs", "pendulum-m-l", "--methods", "vanilla", "--preset", "smoke"],
    "modelbench": ["modelbench", "--env", "pendulum-m-l", "--preset", "smoke"],
    "demo": ["demo", "--preset", "smoke", "--methods", "vanilla"],
    "theory": ["theory"],
    "report": ["report", "{root}"],
    "visualize": ["visualize", "{root}"],
}
OUT_PATHS = ["a file", "under a file", "/dev/null", "too long", "unwritable"]


@pytest.mark.parametrize("command", list(OUT_COMMANDS))
@pytest.mark.parametrize("kind", OUT_PATHS)
def test_an_unusable_out_path_is_one_error_line_before_any_work(command, kind, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    path, needle = {
        "a file": (afile, f"--out {str(afile)!r} is not a directory (a file)"),
        "under a file": (afile / "sub", f"--out {str(afile / 'sub')!r}: {str(afile)!r} is a file, not a directory"),
        "/dev/null": ("/dev/null", "--out '/dev/null' is not a directory (a special file)"),
        "too long": (tmp_path / ("n" * 300), "File name too long"),
        "unwritable": ("/proc/domino-out", "--out '/proc/domino-out': cannot create it in '/proc'"),
    }[kind]
    before = _tree(tmp_path)
    args = [a.format(root=tmp_path) for a in OUT_COMMANDS[command]]
    t0 = __import__("time").perf_counter()
    line = _error_line(run(*args, "--out", str(path)))
    assert needle in line, line
    assert __import__("time").perf_counter() - t0 < 20  # refused up front, not after the work
    assert _tree(tmp_path) == before


def test_sweep_address_that_accepts_tcp_but_is_no_ray_gives_up_fast(tmp_path):
    import socket
    import time

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(5)  # accepts connections (the kernel does), never answers
    port = server.getsockname()[1]
    t0 = time.perf_counter()
    try:
        res = run("sweep", "--envs", "pendulum-m-l", "--methods", "vanilla", "--preset", "smoke",
                  "--address", f"127.0.0.1:{port}", "--out", str(tmp_path / "sw"))
    finally:
        server.close()
    assert time.perf_counter() - t0 < 10
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    (line,) = [line for line in res.stderr.splitlines() if line.startswith("error: ")]  # after the plan's one info line
    assert line.startswith(f"error: cannot reach Ray cluster at 127.0.0.1:{port}: the port accepts TCP connections but "
                           f"gave no gRPC (HTTP/2) answer")


def test_the_ray_probe_accepts_a_grpc_server():
    """Ray's GCS and client server are gRPC servers: the probe must let a real one through."""
    grpc = pytest.importorskip("grpc")
    from concurrent import futures

    from domino.experiments.sweep import _check_reachable

    server = grpc.server(futures.ThreadPoolExecutor(1))
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    try:
        _check_reachable(f"127.0.0.1:{port}")  # no RayConnectionError
    finally:
        server.stop(0)


def test_evaluate_text_with_heads_but_one_start_per_episode():
    """The instruments' text where heads were used but no episode had two starts (no switch rate to print)."""
    from domino.cli import _instrument_lines

    ins = {"plan_imagined_return": 1.0, "plan_real_return": 2.0, "plan_starts": 4, "kstep_mse_reward_dims": {"1": 0.5},
           "head_share": [0.75, 0.25], "head_switch_rate": None, "context_within_share": None}
    assert _instrument_lines(ins).splitlines()[1] == "  heads planned with: 0.75, 0.25 of the starts"
    ins["head_switch_rate"] = 0.5
    assert _instrument_lines(ins).splitlines()[1].endswith("of the starts; switch rate 0.50")
