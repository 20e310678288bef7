"""`domino sweep` on Ray Tune: trials are run directories, retried on failure, skipped when finished, resumed
after a kill; bad input (unknown method, unreachable --address, ...) is one `error:` line and exit 2."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from domino.cli import app
from domino.config import ConfigError
from domino.experiments.sweep import is_complete, load_sweep_file, parse_seeds, plan_trials
from domino.runs import read_metrics

pytest.importorskip("ray.tune")

ROOT = Path(__file__).parents[1]
DOMINO = Path(sys.executable).parent / "domino"
TINY = ["--preset", "smoke", "--set", "collect.episode_length=10", "--set", "eval.episode_length=5"]
runner = CliRunner()

# Test-only hook, loaded by every Ray worker through PYTHONPATH: the first attempt of the seed-0 vanilla
# trial completes one iteration, then raises; Tune must retry it, and the retry must resume the run directory.
FAIL_ONCE = '''
import os, sys
marker = os.environ.get("DOMINO_TEST_FAIL_ONCE")
if marker and any("default_worker" in a for a in sys.argv):
    import copy
    import domino.training.loop as loop
    real = loop.train
    def train(cfg, run_dir, **kw):
        with open(marker + ".nice", "w") as f:  # the trial worker's niceness (Ray's default raises it by 15)
            f.write(str(os.nice(0)))
        if cfg.method == "vanilla" and cfg.seed == 0 and not os.path.exists(marker):
            first = copy.deepcopy(cfg)
            first.iterations = 1
            real(first, run_dir, **kw)
            open(marker, "w").close()
            raise RuntimeError("injected failure after iteration 0")
        return real(cfg, run_dir, **kw)
    loop.train = train
'''


def _error_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("error:")]


def _snapshot(runs: list[Path]) -> dict[Path, tuple[bytes, int]]:
    return {r: ((r / "metrics.jsonl").read_bytes(), (r / "metrics.jsonl").stat().st_mtime_ns) for r in runs}


# ----------------------------------------------------------------------------------------------
# input, no Ray
# ----------------------------------------------------------------------------------------------
def test_parse_seeds():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,2,5") == [0, 2, 5]
    assert parse_seeds("0-2,7,1") == [0, 1, 2, 7]
    assert parse_seeds(3) == [3] and parse_seeds([1, "3-4"]) == [1, 3, 4]
    for bad in ("", "4-2", "-1", "a", "1-", "0,,x"):
        with pytest.raises(ConfigError):
            parse_seeds(bad)


def test_benchmark_config_replaces_the_xargs_script():
    """The sweep config makes the run directories benchmarks/learning_pendulum.sh made, plus oracle and random."""
    spec = load_sweep_file(ROOT / "benchmarks" / "sweeps" / "learning_pendulum.yaml")
    trials = plan_trials(spec["envs"], spec["methods"], spec["seeds"], spec["preset"], spec["set"], ROOT / spec["out"])
    names = {t.run_dir.relative_to(ROOT).as_posix() for t in trials}
    learned = {f"runs/learning/pendulum-m-l/{m}-fast-s{s}" for m in ("domino", "tmcl", "vanilla") for s in range(3)}
    refs = {f"runs/learning/pendulum-m-l/{m}-fast-s{s}" for m in ("oracle", "random") for s in range(3)}
    assert names == learned | refs
    by_name = {t.run_dir.name: t.cfg for t in trials}
    assert by_name["domino-fast-s2"].iterations == 10 and by_name["oracle-fast-s0"].iterations == 1
    assert {c.planner.optimizer.population for c in by_name.values()} == {64}  # every row at the fast planner budget
    assert not (ROOT / "benchmarks" / "learning_pendulum.sh").exists()


@pytest.mark.parametrize("args, needle", [
    (["--envs", "pendulum-m-l", "--methods", "vanilla,bogus"], "unknown method 'bogus'"),
    (["--envs", "nope", "--methods", "vanilla"], "unknown env"),
    (["--envs", "pendulum-m-l", "--methods", "vanilla", "--seeds", "2-1"], "invalid seeds"),
    (["--envs", "pendulum-m-l", "--methods", "vanilla", "--set", "planner.nope=1"], "unknown config key"),
    (["--methods", "vanilla"], "--envs and --methods are required"),
    (["--config", "does-not-exist.yaml"], "does not exist"),
    (["--envs", "pendulum-m-l", "--methods", "vanilla", "--address", "127.0.0.1:1"], "cannot reach Ray cluster at 127.0.0.1:1"),
    (["--envs", "pendulum-m-l", "--methods", "ppo+vanilla"], "'vanilla' has no context encoder for PPO to read"),
    (["--envs", "pendulum-m-l", "--methods", "ppo+bogus"], "after 'ppo+' comes the method of the encoder run"),
    (["--envs", "pendulum-m-l", "--methods", "ppo", "--ppo-set", "nope=1"], "unknown PPO config key 'nope'"),
    (["--envs", "pendulum-m-l", "--methods", "ppo", "--ppo-preset", "demo"], "valid PPO presets: fast, paper, smoke"),
    (["--envs", "pendulum-m-l", "--methods", "ppo+domino", "--preset", "smoke"], "its encoder run"),
])
def test_bad_input_is_one_error_line_and_exit_2(tmp_path, args, needle):
    t0 = time.perf_counter()
    result = runner.invoke(app, ["sweep", *args, "--out", str(tmp_path)])
    assert result.exit_code == 2, result.output
    errors = _error_lines(result.stderr)
    assert len(errors) == 1 and needle in errors[0], result.output
    assert "Traceback" not in result.output
    assert time.perf_counter() - t0 < 20  # an unreachable address fails at once (Ray alone retries ~10 min)
    assert not (tmp_path / "_ray").exists()  # nothing was launched


# ----------------------------------------------------------------------------------------------
# on an embedded local Ray
# ----------------------------------------------------------------------------------------------
def test_two_trial_sweep_retries_reports_and_skips_finished_trials(tmp_path, monkeypatch):
    """vanilla (2 iterations, failing once after the first) + random: 2 complete run directories, a retry that
    resumed from the checkpoint, a report; the same command again runs nothing."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(FAIL_ONCE)
    marker = tmp_path / "failed-once"
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(hook), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("DOMINO_TEST_FAIL_ONCE", str(marker))
    out = tmp_path / "runs"
    args = ["sweep", "--envs", "pendulum-m-l", "--methods", "vanilla,random", "--seeds", "0", *TINY,
            "--set", "iterations=2", "--out", str(out)]

    t0 = time.perf_counter()
    result = runner.invoke(app, [*args, "--report"])
    first_s = time.perf_counter() - t0
    assert result.exit_code == 0, result.output
    runs = [out / "pendulum-m-l" / "vanilla-smoke-s0", out / "pendulum-m-l" / "random-smoke-s0"]
    trials = plan_trials("pendulum-m-l", "vanilla,random", "0", "smoke",
                         {"iterations": 2, "collect.episode_length": 10, "eval.episode_length": 5}, out)
    assert [t.run_dir for t in trials] == runs and all(is_complete(t) for t in trials)
    lines = {r.name: (r / "metrics.jsonl").read_text().splitlines() for r in runs}
    assert len(lines["vanilla-smoke-s0"]) == 2 and len(lines["random-smoke-s0"]) == 1
    assert (runs[0] / "checkpoint.pt").exists() and (runs[0] / "config.yaml").exists()
    # the injected failure happened, Tune retried the trial and the retry continued after iteration 0
    assert marker.exists()
    assert "retry   pendulum-m-l/vanilla-smoke-s0" in result.stderr and "injected failure" in result.stderr
    vanilla_log = (out / "_ray" / "logs" / "pendulum-m-l_vanilla-smoke-s0.log").read_text()
    assert "resuming after iteration 0" in vanilla_log
    # the report over the sweep's root
    assert (out / "results.md").exists() and "| random | 1 |" in (out / "results.md").read_text()
    assert "running 2 trials on an embedded local Ray" in result.stderr
    assert int(Path(f"{marker}.nice").read_text()) == os.nice(0)  # trials at the sweep's own niceness
    print(f"\n2-trial sweep with one retry: {first_s:.1f} s; {result.stderr.splitlines()[1]}")

    before = _snapshot(runs)
    t0 = time.perf_counter()
    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    assert "skipping 2 finished trials" in again.stderr and "running" not in again.stderr  # Ray not even started
    assert _snapshot(runs) == before  # byte-identical and untouched
    assert "report: domino report" in again.stdout
    assert time.perf_counter() - t0 < 15

    # the same root with another config is refused before Ray starts
    other = runner.invoke(app, [*args, "--set", "planner.horizon=3"])
    assert other.exit_code == 2 and "made with another config" in _error_lines(other.stderr)[0]


def _wait_for(predicate, timeout: float, proc: subprocess.Popen | None = None) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        if proc is not None and proc.poll() is not None:
            return predicate()
        time.sleep(0.1)
    return False


def test_killed_sweep_restarts_without_rerunning_finished_trials(tmp_path):
    """SIGKILL the sweep's process group once one trial has finished and the other is past its first iteration;
    the restart leaves the finished one byte-identical and completes the other from its checkpoint."""
    out = tmp_path / "runs"
    # 3 iterations of ~1 s each (100-step collection): wide enough a window to kill the second trial mid-run
    sets = {"iterations": 3, "collect.episode_length": 100, "eval.episode_length": 60}
    cmd = [str(DOMINO), "sweep", "--envs", "pendulum-m-l", "--methods", "vanilla", "--seeds", "0-1", "--preset", "smoke",
           *[a for k, v in sets.items() for a in ("--set", f"{k}={v}")], "--max-concurrent", "1", "--out", str(out)]
    trials = plan_trials("pendulum-m-l", "vanilla", "0-1", "smoke", sets, out)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def one_done_other_running() -> bool:
        return sorted(len(read_metrics(t.run_dir)) for t in trials) == [1, 3]

    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, start_new_session=True, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert _wait_for(one_done_other_running, 240, proc), "no moment with one trial done and one running"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        killed_log = proc.communicate()[0]
    finished = next(t for t in trials if is_complete(t))
    unfinished = next(t for t in trials if t is not finished)
    finished_bytes = (finished.run_dir / "metrics.jsonl").read_bytes()
    partial = (unfinished.run_dir / "metrics.jsonl").read_text().splitlines() if (unfinished.run_dir / "metrics.jsonl").exists() else []
    # Ray's worker survives a kill of the driver's group; the sweep's watchdog must end it within a second or so,
    # so it cannot race the restarted sweep on the same run directory
    time.sleep(4)
    assert not is_complete(unfinished), "an orphaned trial kept training after its sweep was killed"
    partial_after = (unfinished.run_dir / "metrics.jsonl").read_text().splitlines() if (unfinished.run_dir / "metrics.jsonl").exists() else []
    assert partial_after == partial

    t0 = time.perf_counter()
    again = subprocess.run(cmd, cwd=tmp_path, env=env, text=True, capture_output=True, timeout=300)
    restart_s = time.perf_counter() - t0
    assert again.returncode == 0, again.stderr + killed_log
    assert "skipping 1 finished trial" in again.stderr and "running 1 trial " in again.stderr, again.stderr
    assert f"start   {finished.name}" not in again.stderr and f"start   {unfinished.name}" in again.stderr
    assert (finished.run_dir / "metrics.jsonl").read_bytes() == finished_bytes
    assert is_complete(unfinished)
    resumed = (unfinished.run_dir / "metrics.jsonl").read_text().splitlines()
    assert len(resumed) == 3 and partial and resumed[: len(partial)] == partial  # kept, not redone
    log = (out / "_ray" / "logs" / f"{unfinished.name.replace('/', '_')}.log").read_text()
    assert f"resuming after iteration {len(partial) - 1}" in log
    print(f"\nkilled with {len(partial)} of 3 iterations of {unfinished.name} done; restart took {restart_s:.1f} s")


@pytest.mark.slow
def test_trial_that_fails_every_retry_is_one_error_line_and_exit_1(tmp_path):
    """A run directory that cannot resume (corrupt checkpoint): retried, then reported; the other trial completes."""
    out = tmp_path / "runs"
    run = out / "pendulum-m-l" / "vanilla-smoke-s0"
    base = ["--preset", "smoke", "--set", "collect.episode_length=10", "--set", "eval.episode_length=5"]
    first = runner.invoke(app, ["train", "--env", "pendulum-m-l", "--method", "vanilla", *base, "--set", "iterations=1",
                                "--out", str(run), "--no-progress"])
    assert first.exit_code == 0, first.output
    (run / "checkpoint.pt").write_text("garbage")
    result = runner.invoke(app, ["sweep", "--envs", "pendulum-m-l", "--methods", "vanilla,random", "--seeds", "0", *base,
                                 "--set", "iterations=2", "--max-failures", "1", "--out", str(out)])
    assert result.exit_code == 1, result.output
    errors = _error_lines(result.stderr)
    assert len(errors) == 1 and "1 trial(s) failed after 1 retry: pendulum-m-l/vanilla-smoke-s0" in errors[0]
    assert "corrupt checkpoint" in errors[0] and "Traceback" not in result.output
    assert result.stderr.count("start   pendulum-m-l/vanilla-smoke-s0") == 2  # the first attempt and one retry
    assert len(read_metrics(out / "pendulum-m-l" / "random-smoke-s0")) == 1


# ----------------------------------------------------------------------------------------------
# PPO trials: `ppo` and `ppo+<method>` (the frozen encoder of a model-based run of the same env and seed)
# ----------------------------------------------------------------------------------------------
ENCODER_SET = {"iterations": 1, "model.epochs": 1}  # a tiny model-based run: seconds


def _tiny_encoder(run_dir: Path, method: str = "domino", seed: int = 0) -> Path:
    from domino import config as C
    from domino.training.loop import train

    train(C.build_config("pendulum-m-l", method, "smoke", seed, ENCODER_SET), run_dir, progress=False)
    return run_dir


def test_ppo_methods_plan_their_run_directories_encoders_and_rounds(tmp_path):
    from domino.experiments.sweep import schedule
    from domino.training import ppo

    out = tmp_path / "runs"
    trials = plan_trials("pendulum-m-l", "domino,ppo,PPO+Domino,oracle", "0-1", "smoke", {"iterations": 1}, out,
                         ppo_overrides={"total_steps": 600})
    d = out / "pendulum-m-l"
    by = {t.run_dir.name: t for t in trials}
    assert list(by) == ["domino-smoke-s0", "domino-smoke-s1", "ppo-smoke-s0", "ppo-smoke-s1", "ppo+domino-smoke-s0",
                        "ppo+domino-smoke-s1", "oracle-smoke-s0", "oracle-smoke-s1"]
    p0 = by["ppo+domino-smoke-s1"]
    assert p0.ppo and p0.encoder == d / "domino-smoke-s1" and p0.cfg.method == "ppo+domino" and p0.cfg.encoder_method == "domino"
    assert p0.cfg.encoder_config is None  # loaded once the encoder run is finished (resolve_ppo)
    assert (p0.cfg.preset, p0.cfg.total_steps, p0.cfg.iterations) == ("smoke", 600, 3)  # ppo_set: PPO trials only
    assert by["domino-smoke-s0"].cfg.iterations == 1 and not by["domino-smoke-s0"].ppo
    assert ppo.ppo_to_dict(by["ppo-smoke-s0"].cfg) == ppo.ppo_to_dict(ppo.build_ppo_config("pendulum-m-l", "smoke", 0, {"total_steps": 600}))
    first, second = schedule(trials, trials)  # the encoders are trials of the sweep: their PPO trials wait for them
    assert [t.run_dir.name for t in second] == ["ppo+domino-smoke-s0", "ppo+domino-smoke-s1"] and len(first) == 6
    # the PPO preset: --preset where that is a PPO preset's name too, else fast; or --ppo-preset
    assert {t.cfg.preset for t in plan_trials("pendulum-m-l", "ppo", "0", "demo", {}, out)} == {"fast"}
    assert plan_trials("pendulum-m-l", "ppo", "0", "demo", {}, out, ppo_preset="paper")[0].run_dir == d / "ppo-paper-s0"
    # the encoder run elsewhere: --encoder-preset, --encoder-seed, --encoder-root
    (t,) = plan_trials("pendulum-m-l", "ppo+tmcl", "3", "fast", {}, out, encoder_preset="demo", encoder_seed=0,
                       encoder_root=tmp_path / "enc")
    assert t.encoder == tmp_path / "enc" / "pendulum-m-l" / "tmcl-demo-s0" and t.run_dir == d / "ppo+tmcl-fast-s3"
    with pytest.raises(ConfigError, match=r"its encoder run .*tmcl-demo-s0' does not exist; train it first \(`domino "
                                          r"train --env pendulum-m-l --method tmcl --preset demo --seed 0 --out "):
        schedule([t], [t])
    # an unfinished encoder run outside the sweep is refused too; a finished one is resolved to its weights
    enc = _tiny_encoder(d / "domino-smoke-s0")
    (t,) = plan_trials("pendulum-m-l", "ppo+domino", "0", "smoke", {}, out)
    saved = (enc / "config.yaml").read_text()
    (enc / "config.yaml").write_text(saved.replace("iterations: 1\n", "iterations: 2\n", 1))
    with pytest.raises(ConfigError, match=r"is unfinished \(1 of 2 iterations\); finish it \(`domino train --out .*\) "
                                          r"or add method domino to the sweep"):
        schedule([t], [t])
    (enc / "config.yaml").write_text(saved)
    from domino.experiments.sweep import resolve_ppo

    assert schedule([t], [t]) == ([t], [])
    full = resolve_ppo(t)
    built = ppo.build_ppo_config("pendulum-m-l", "smoke", 0, encoder=enc)  # = `domino train-ppo --encoder ENC`
    assert ppo.ppo_to_dict(full) == ppo.ppo_to_dict(built) and full.encoder_iteration == 0
    # a PPO variant: its own run directories and PPO overrides
    spec_file = tmp_path / "sweep.yaml"
    spec_file.write_text("envs: [pendulum-m-l]\nmethods: [ppo]\nppo_preset: smoke\nppo_set: {total_steps: 800}\n"
                         "variants:\n  - {name: ppo-kl, method: ppo, set: {objective: adaptive_kl}}\n")
    spec = load_sweep_file(spec_file)
    trials = plan_trials(spec["envs"], spec["methods"], 0, "fast", {}, out, ppo_preset=spec["ppo_preset"],
                         ppo_overrides=spec["ppo_set"])
    assert [(t.run_dir.name, t.cfg.objective, t.cfg.total_steps) for t in trials] == [
        ("ppo-smoke-s0", "clip", 800), ("ppo-kl-smoke-s0", "adaptive_kl", 800)]


def test_ppo_sweep_trains_its_encoder_first_resumes_and_skips_ppo_trials(tmp_path):
    """domino (a tiny model-based run) + ppo + ppo+domino on Ray: ppo+domino runs in a second round, after the domino
    trial it reads; the ppo trial's directory was killed after iteration 0 and resumes. Both PPO runs equal direct
    `train_ppo` runs of the same configs; a rerun starts nothing."""
    import torch

    from domino.training import ppo
    from domino.runs import load_checkpoint

    out = tmp_path / "runs"
    d = out / "pendulum-m-l"
    plain = ppo.build_ppo_config("pendulum-m-l", "smoke", 0)
    ppo.train_ppo(plain, d / "ppo-smoke-s0", progress=False, stop_after=1)  # "killed" after iteration 0
    assert len(read_metrics(d / "ppo-smoke-s0")) == 1
    args = ["sweep", "--envs", "pendulum-m-l", "--methods", "domino,ppo,ppo+domino", "--seeds", "0", "--preset", "smoke",
            *[a for k, v in ENCODER_SET.items() for a in ("--set", f"{k}={v}")], "--out", str(out)]
    t0 = time.perf_counter()
    result = runner.invoke(app, args)
    sweep_s = time.perf_counter() - t0
    assert result.exit_code == 0, result.output
    err = result.stderr
    assert "PPO preset 'smoke'" in err and "resuming 1 unfinished trial from its checkpoint" in err
    assert "then 1 PPO trial after the encoder run this sweep trains: pendulum-m-l/ppo+domino-smoke-s0" in err
    assert "running 2 trials on an embedded local Ray" in err and "running 1 PPO trial whose encoder runs are done" in err
    assert err.index("done    pendulum-m-l/domino-smoke-s0") < err.index("start   pendulum-m-l/ppo+domino-smoke-s0")
    log = (out / "_ray" / "logs" / "pendulum-m-l_ppo-smoke-s0.log").read_text()
    assert "resuming after iteration 0 (200 env steps)" in log
    enc = d / "domino-smoke-s0"
    assert len(read_metrics(enc)) == 1 and (enc / "checkpoint.pt").exists()  # --set: the model-based trials only
    # the numbers: each PPO run equals an uninterrupted `train_ppo` of the same config outside Ray
    with_enc = ppo.build_ppo_config("pendulum-m-l", "smoke", 0, encoder=enc)  # = `domino train-ppo --encoder ENC`
    strip = lambda rs: [{k: v for k, v in r.items() if k not in ppo.TIMING_KEYS} for r in rs]  # noqa: E731
    for name, cfg in (("ppo-smoke-s0", plain), ("ppo+domino-smoke-s0", with_enc)):
        got = read_metrics(d / name)
        assert [r["env_steps"] for r in got] == [200, 400] and [r["iteration"] for r in got] == [0, 1]
        assert strip(got) == strip(ppo.train_ppo(cfg, tmp_path / "direct" / name, progress=False))
        assert ppo.ppo_to_dict(ppo.load_ppo_config(d / name)) == ppo.ppo_to_dict(cfg)
    saved = ppo.load_ppo_config(d / "ppo+domino-smoke-s0")
    assert saved.encoder == str(enc.resolve()) and saved.encoder_method == "domino" and saved.encoder_iteration == 0
    weights, original = load_checkpoint(d / "ppo+domino-smoke-s0")["encoder"], load_checkpoint(enc)["trainer"]["world_model"]
    assert weights.keys() == original.keys() and all(torch.equal(weights[k], original[k]) for k in weights)
    print(f"\nPPO sweep (domino, then ppo+domino; ppo resumed): {sweep_s:.1f} s")

    runs = [enc, d / "ppo-smoke-s0", d / "ppo+domino-smoke-s0"]
    before = _snapshot(runs)
    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    assert "skipping 3 finished trials" in again.stderr and "running" not in again.stderr  # Ray not started
    assert _snapshot(runs) == before


def test_ppo_benchmark_config_plans_the_readme_ppo_runs():
    """benchmarks/sweeps/ppo_pendulum.yaml: the README's PPO table (fast, seeds 0-2, seed-0 encoders) + oracle, random."""
    from domino.training import ppo

    spec = load_sweep_file(ROOT / "benchmarks" / "sweeps" / "ppo_pendulum.yaml")
    trials = plan_trials(spec["envs"], spec["methods"], spec["seeds"], spec["preset"], spec["set"], ROOT / spec["out"],
                         ppo_preset=spec["ppo_preset"], ppo_overrides=spec["ppo_set"], encoder_seed=spec["encoder_seed"])
    d = ROOT / "runs" / "ppo" / "pendulum-m-l"
    methods = ("ppo", "ppo+tmcl", "ppo+domino", "ppo+oracle-context", "oracle", "random")
    assert {t.run_dir for t in trials} == {d / f"{m}-fast-s{s}" for m in methods for s in range(3)}
    for t in trials:
        if t.ppo:
            assert t.cfg.total_steps == 200_000 and t.cfg.iterations == 20
            assert ppo.ppo_to_dict(t.cfg) == {**ppo.ppo_to_dict(ppo.build_ppo_config("pendulum-m-l", "fast", t.cfg.seed)),
                                              "method": t.cfg.method, "encoder": t.cfg.encoder,
                                              "encoder_method": t.cfg.encoder_method}
        method = t.run_dir.name.rsplit("-fast-", 1)[0]
        assert t.encoder == (d / f"{method.removeprefix('ppo+')}-fast-s0" if method.startswith("ppo+") else None)


def test_a_run_made_under_another_name_is_the_trial(tmp_path):
    """A finished variant run equal to a preset's plain run (paper-model + full epochs = `mujoco`) is that trial:
    planned to its directory and complete, so the sweep does not train it again; any other change is not."""
    from domino import config as C
    from domino.runs import write_config

    same = tmp_path / "hopper-m-d" / "vanilla-full-paper-model-s1"
    other = tmp_path / "hopper-m-d" / "vanilla-h30-paper-model-s1"
    for run_dir, extra in ((same, {}), (other, {"planner.horizon": 30})):
        run_dir.mkdir(parents=True)
        cfg = C.build_config("hopper-m-d", "vanilla", "paper-model", 1, {"model.max_batches_per_epoch": 0, **extra})
        write_config(run_dir, C.to_dict(cfg))
        (run_dir / "metrics.jsonl").write_text("".join('{"iteration": %d}\n' % i for i in range(cfg.iterations)))
    trials = {t.name: t for t in plan_trials("hopper-m-d", "vanilla", "0-1", "mujoco", {}, tmp_path)}
    assert trials["hopper-m-d/vanilla-mujoco-s1"].run_dir == same and is_complete(trials["hopper-m-d/vanilla-mujoco-s1"])
    assert trials["hopper-m-d/vanilla-mujoco-s0"].run_dir == tmp_path / "hopper-m-d" / "vanilla-mujoco-s0"
    assert not is_complete(trials["hopper-m-d/vanilla-mujoco-s0"])
    assert plan_trials("hopper-m-d", "vanilla", 1, "mujoco", {"planner.horizon": 30}, tmp_path)[0].run_dir == other
    h25 = plan_trials("hopper-m-d", "vanilla", 1, "mujoco", {"planner.horizon": 25}, tmp_path)[0]
    assert h25.run_dir == tmp_path / "hopper-m-d" / "vanilla-mujoco-s1" and not is_complete(h25)


def test_a_longer_run_of_the_same_config_is_a_finished_shorter_trial(tmp_path):
    """A 10-iteration variant run equal to `mujoco` bar its iterations is the 5-iteration `mujoco` trial where its
    iteration 4 is evaluated (its first five iterations are that run); not where it stopped earlier, nor where
    iteration 4 was not evaluated (eval.every), nor where anything else differs."""
    from domino import config as C
    from domino.runs import write_config

    def make(name: str, seed: int, done: int, extra: dict, skip: tuple[int, ...] = ()) -> Path:
        run_dir = tmp_path / "hopper-m-d" / name
        run_dir.mkdir(parents=True)
        cfg = C.build_config("hopper-m-d", "vanilla", "paper-model", seed,
                             {"model.max_batches_per_epoch": 0, "iterations": 10, **extra})
        write_config(run_dir, C.to_dict(cfg))
        (run_dir / "metrics.jsonl").write_text("".join(
            '{"iteration": %d%s}\n' % (i, "" if i in skip else ', "test_return": 1.0') for i in range(done)))
        return run_dir

    long = make("vanilla-full-paper-model-s0", 0, 7, {})
    make("vanilla-full-paper-model-s1", 1, 4, {})  # stopped before iteration 4
    make("vanilla-full-paper-model-s2", 2, 10, {}, skip=(4,))  # iteration 4 not evaluated
    make("vanilla-lr-paper-model-s3", 3, 10, {"model.lr": 0.5})
    trials = {t.cfg.seed: t for t in plan_trials("hopper-m-d", "vanilla", "0-3", "mujoco", {}, tmp_path)}
    assert trials[0].run_dir == long and is_complete(trials[0])
    for seed in (1, 2, 3):
        assert trials[seed].run_dir == tmp_path / "hopper-m-d" / f"vanilla-mujoco-s{seed}" and not is_complete(trials[seed])


@pytest.mark.parametrize("path", sorted((ROOT / "benchmarks" / "sweeps").glob("*.yaml")), ids=lambda p: p.name)
def test_every_committed_sweep_config_plans(path):
    """Each benchmarks/sweeps/*.yaml loads and every trial validates (typos in a config fail here, not hours in)."""
    spec = load_sweep_file(path)
    trials = plan_trials(spec["envs"], spec["methods"], spec["seeds"], spec["preset"], spec["set"], ROOT / spec["out"],
                         ppo_preset=spec.get("ppo_preset"), ppo_overrides=spec.get("ppo_set"),
                         encoder_preset=spec.get("encoder_preset"), encoder_seed=spec.get("encoder_seed"))
    assert len(trials) >= len(spec["envs"]) and all(t.run_dir.is_relative_to(ROOT / spec["out"]) for t in trials)
