"""The ``domino`` command: envs, train, evaluate, demo, bench."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from domino.presets import list_ppo_presets, list_presets  # light: pathlib
from domino.runs import VISUALIZE, run_name  # light: yaml, numpy (the CLI imports its heavy parts lazily)

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="DOMINO: decomposed mutual-information context learning for meta-RL under multiple confounders.",
    pretty_exceptions_enable=False,
)


def _fail(exc: BaseException) -> None:
    """One clear line on stderr and a non-zero exit (never a traceback for bad input)."""
    if isinstance(exc, OSError) and exc.strerror and exc.filename is not None:  # a file-system error: name the path
        msg = f"{exc.strerror}: {str(exc.filename)!r}" + (f" -> {str(exc.filename2)!r}" if exc.filename2 else "")
    else:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(2)


def _user_errors() -> tuple[type[BaseException], ...]:
    from domino.config import ConfigError
    from domino.envs import ConfounderError, UnknownEnvError
    from domino.runs import RunDirError

    return (ConfigError, ConfounderError, UnknownEnvError, RunDirError, FloatingPointError, ValueError, OSError)


def _one_of(names: list[str]) -> str:
    """``["a", "b", "c"]`` -> ``"a, b or c"`` (the presets a ``--preset`` help lists, read from their files)."""
    return ", ".join(names[:-1]) + f" or {names[-1]}" if len(names) > 1 else "".join(names)


def _out_dir(value: Optional[str], flag: str = "--out") -> Optional[Path]:
    """An output directory option, checked before any work (RunDirError: empty, a file, under a file, too long,
    not writable); None stays None."""
    from domino.runs import check_out_dir

    return None if value is None else check_out_dir(value, flag)


@app.command()
def envs(
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    effect: bool = typer.Option(False, "--effect", help="Also measure how much each confounder changes one step: the "
                                "mean squared difference of s' between the ends of its train range from the same "
                                "state and action (400 random-action steps per env, a few seconds)."),
) -> None:
    """List every env: id, obs/action dims, step limit, confounders and their train/test sets."""
    from domino.envs.registry import describe_all

    rows = describe_all()
    if effect:
        from domino.envs.sensitivity import confounder_effect

        for r in rows:
            r["effect"] = confounder_effect(r["id"])
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    splits = list(dict.fromkeys(s for r in rows for s in r["splits"]))  # every split of every env
    extra = ["one-step effect (× the step)"] if effect else []
    table = Table("id (alias)", "obs", "act", "steps", "confounder", *splits, *extra)
    for r in rows:
        for i, name in enumerate(r["confounders"]):
            fmt = lambda vals: ", ".join(f"{v:g}" for v in vals)  # noqa: E731
            head = (f"{r['id']} ({r['alias']})", str(r["obs_dim"]), str(r["act_dim"]), str(r["max_episode_steps"])) if i == 0 else ("",) * 4
            cells = [fmt(r["splits"][sp][name]) if sp in r["splits"] else "" for sp in splits]
            if effect:
                e = r["effect"]
                cells.append(f"{e['effect'][name]:.3g} ({e['effect'][name] / e['mean_sq_delta']:.2g})")
            table.add_row(*head, name, *cells)
    Console(width=None if sys.stdout.isatty() else 200).print(table)


@app.command()
def train(
    env: Optional[str] = typer.Option(None, "--env", help="Env id (domino/Pendulum-m-l-v0) or alias (pendulum-m-l)."),
    method: Optional[str] = typer.Option(None, "--method", help="domino, mino, tmcl, cadm, vanilla, ria, or the privileged oracle-context (case-insensitive)."),
    preset: str = typer.Option("paper", "--preset", help=f"{_one_of(list_presets())}: paper is the appendix, reference-code the release, the others budgets for a CPU (mujoco: the MuJoCo half of the suite); docs/presets.md gives every value of each."),
    seed: int = typer.Option(0, "--seed", help="Seed of everything in the run, 0 to 2**31-1."),
    out_: Optional[str] = typer.Option(None, "--out", help="Run directory (default runs/<env>/<method>-<preset>-s<seed>)."),
    set_: list[str] = typer.Option([], "--set", help="Override a config value, e.g. --set planner.horizon=20 (repeatable)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    restart: bool = typer.Option(False, "--restart", help="Delete the run directory's buffer, metrics, checkpoint and TensorBoard events and start over (config.yaml must match)."),
) -> None:
    """Train a method with the model-based loop (Algorithm 1); re-running on a run directory resumes it."""
    try:
        from domino import config as C
        from domino.runs import load_run_config
        from domino.training.loop import train as run_train

        C.check_seed(seed, "--seed")
        out = _out_dir(out_)
        if env is None and method is None and out is not None and (out / "config.yaml").exists():
            cfg = load_run_config(out)  # resume with the saved config
            for key, value in C.parse_overrides(set_).items():
                if key != "iterations":  # the one value a run may change: more iterations extend it
                    raise C.ConfigError(f"--set {key} cannot change an existing run (only iterations can); "
                                        f"start a new run directory for other values")
                cfg.iterations = C.coerce("iterations", "int", value)
                C.validate(cfg)
        else:
            if env is None or method is None:
                raise C.ConfigError("--env and --method are required (or --out of an existing run directory to resume)")
            cfg = C.build_config(env, method, preset, seed, C.parse_overrides(set_))
        from domino.envs import env_info

        out = out or _out_dir(str(Path("runs") / run_name(env_info(cfg.env).alias, cfg.method, cfg.preset, cfg.seed)))
        records = run_train(cfg, out, progress=progress, log=lambda m: typer.echo(m, err=True), restart=restart)
    except _user_errors() as exc:
        _fail(exc)
    last = records[-1]
    typer.echo(f"{out}: iteration {last['iteration']}, test_return {last['test_return']:.2f}, "
               f"train_return {last['train_return']:.2f}, pred_error_test {last['pred_error_test']:.4g}")


@app.command()
def baseline(
    agent: str = typer.Option(..., "--agent", help="oracle (CEM on the env's true dynamics: the ceiling at the planner budget) or random (uniform actions: the floor)."),
    env: str = typer.Option(..., "--env", help="Env id or alias."),
    preset: str = typer.Option("paper", "--preset", help="Preset whose planner budget and evaluation protocol to use."),
    seed: int = typer.Option(0, "--seed", help="Seed of the evaluation, 0 to 2**31-1."),
    out_: Optional[str] = typer.Option(None, "--out", help="Run directory (default runs/<env>/<agent>-<preset>-s<seed>)."),
    set_: list[str] = typer.Option([], "--set", help="Override a config value, e.g. --set planner.horizon=30 (model.* values do not apply)."),
) -> None:
    """Evaluate a reference agent once with a preset's planner and protocol; writes a run directory like `train`."""
    try:
        from domino import config as C
        from domino.envs import env_info
        from domino.experiments.baseline import run_baseline

        agent = C.canonical_agent(agent)
        C.check_seed(seed, "--seed")
        out = _out_dir(out_)
        cfg = C.build_config(env, agent, preset, seed, C.parse_overrides(set_))
        out = out or _out_dir(str(Path("runs") / run_name(env_info(cfg.env).alias, agent, cfg.preset, cfg.seed)))
        record = run_baseline(cfg, out, progress=True, log=lambda m: typer.echo(m, err=True))[-1]
    except _user_errors() as exc:
        _fail(exc)
    typer.echo(f"{out}: {agent} test_return {record['test_return']:.2f}, train_return {record['train_return']:.2f}")


@app.command()
def evaluate(
    run_dir: Path = typer.Argument(..., help="A run directory made by `domino train` (the MPC agent) or `domino train-ppo` (the PPO policy)."),
    split: str = typer.Option("test", "--split", help="test (unseen confounders) or train."),
    episodes: int = typer.Option(5, "--episodes", help="Episodes per setting (fresh reset noise each)."),
    seed: int = typer.Option(12345, "--seed", help="Seed of the evaluation episodes' reset noise (and of the planner)."),
    overrides: Optional[list[str]] = typer.Option(None, "--set", help="Plan with another planner budget, e.g. --set planner.horizon=30 (planner.*, eval.*; repeatable)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Evaluate a run's last checkpoint: mean return per confounder setting of a split.

    Training's test_return is one episode per setting with reset seeds derived from (run seed, iteration);
    this draws its own episodes (--seed), so the two differ by episode-to-episode variation. With --set the
    trained model plans under another planner budget (is the planner or the model the limit?).
    """
    try:
        from domino.config import parse_overrides
        from domino.training.evaluation import evaluate_run

        result = evaluate_run(run_dir, split, episodes, seed=seed, overrides=parse_overrides(overrides or []))
    except _user_errors() as exc:
        _fail(exc)
    if as_json:
        from domino.utils import jsonable

        typer.echo(json.dumps(jsonable(result), indent=2))
        return
    changed = "".join(f", {k}={v}" for k, v in result.get("overrides", {}).items())
    typer.echo(f"{result['method']} on {result['env']} ({result['split']} split, iteration {result['iteration']}, "
               f"{result['episodes_per_setting']} episode(s) per setting{changed})")
    for key, value in result["return_by_setting"].items():
        typer.echo(f"  {key:40s} {value:10.2f}")
    error = "n/a (no model)" if result["pred_error"] is None else f"{result['pred_error']:.4g}"
    typer.echo(f"  {'mean':40s} {result['mean_return']:10.2f}   one-step pred error {error}")
    if result.get("instruments"):
        typer.echo(_instrument_lines(result["instruments"]))


def _instrument_lines(ins: dict) -> str:
    """`domino evaluate`'s instruments on its episodes (domino.training.instruments.plan_check), in words."""
    k = max(ins["kstep_mse_reward_dims"], key=int, default=None)
    lines = [f"  plans: imagined {ins['plan_imagined_return']:.2f} vs real {ins['plan_real_return']:.2f} "
             f"({ins['plan_starts']} starts)"
             + (f"; k-step MSE on the reward's dims k=1 {ins['kstep_mse_reward_dims']['1']:.3g}, "
                f"k={k} {ins['kstep_mse_reward_dims'][k]:.3g}" if k is not None else "")]
    if ins.get("head_share") is not None:
        switches = ins.get("head_switch_rate")  # None with one start per episode: no consecutive pair
        lines.append(f"  heads planned with: {', '.join(f'{v:.2f}' for v in ins['head_share'])} of the starts"
                     + (f"; switch rate {switches:.2f}" if switches is not None else ""))
    if ins.get("context_within_share") is not None:  # a context
        lines.append(f"  context within-episode share of its variance {ins['context_within_share']:.2f} "
                     f"(0: constant per episode, 1: no better than the time in an episode)")
    return "\n".join(lines)


@app.command()
def report(
    roots: list[Path] = typer.Argument(..., help="Folders of run directories (any depth), read as one, e.g. "
                                                 "results/mujoco results/unfinished/mujoco."),
    out_: Optional[str] = typer.Option(None, "--out", help="Where results.md and the PNGs go (default: the first ROOT)."),
    at_steps: Optional[int] = typer.Option(None, "--at-steps", min=1, help="Score every run at its last iteration "
                                           "within this many env steps collected (a 20k-step run beside 10k-step ones)."),
) -> None:
    """results.md + learning-curve PNGs from run directories, grouped by env and planner budget: raw returns (mean ± std
    over seeds) and scores normalised by the oracle/random rows of the same budget (mean and IQM, 95 % CIs). A row takes
    one run per seed: two runs of one seed of a method at one budget are refused (a directory under two ROOTs is one)."""
    try:
        from domino.experiments.report import report as make_report

        for root in roots:
            if not root.is_dir():
                raise FileNotFoundError(f"{str(root)!r} is not a directory of run directories" if root.exists()
                                        else f"report root {str(root)!r} does not exist")
        out = _out_dir(out_) if out_ is not None else _out_dir(str(roots[0]), "ROOT")
        typer.echo(make_report(roots, out, max_env_steps=at_steps))
    except _user_errors() as exc:
        _fail(exc)


@app.command()
def collect(
    source: Path = typer.Argument(..., help="A folder of run directories (any depth), e.g. a worktree's results/mujoco."),
    dest: Path = typer.Argument(..., help="The committed results tree they go to, at the same relative paths."),
    unfinished_: Optional[str] = typer.Option(None, "--unfinished", help="Where unfinished runs go (default: skipped); a finished run's copy there is removed."),
) -> None:
    """Copy the small outputs of run directories (config.yaml, metrics.jsonl, variant.yaml, evaluate.json, visualize's json/md; no
    buffer, no checkpoint) into a results tree to commit: `domino report` and `domino sweep` read them there."""
    try:
        from domino.experiments.collect import collect as collect_runs

        if not source.is_dir():
            raise FileNotFoundError(f"source {str(source)!r} is not a directory of run directories")
        kept = collect_runs(source, _out_dir(str(dest), "DEST"),
                            _out_dir(unfinished_, "--unfinished") if unfinished_ is not None else None)
    except _user_errors() as exc:
        _fail(exc)
    for k in kept:
        typer.echo(f"{'finished' if k.finished else 'unfinished'} ({k.done} of {k.total} iterations): {k.target}")
    if not kept:
        typer.echo(f"no run directories to collect under {source}")


@app.command()
def status(
    root: Path = typer.Argument(..., help="A folder of run directories (any depth), e.g. runs or a worktree's results."),
) -> None:
    """Where each run directory stands: iterations done of planned, env steps, wall minutes of the last completed
    iteration, and whether a process is writing it (running), it is finished, or it stopped (resumable when it has
    a checkpoint). Reads only; takes no lock."""
    try:
        from domino.experiments.status import format_status, tree_status

        if not root.is_dir():
            raise FileNotFoundError(f"{str(root)!r} is not a directory of run directories")
        typer.echo(format_status(tree_status(root), root))
    except _user_errors() as exc:
        _fail(exc)


@app.command()
def demo(
    out_: str = typer.Option("runs/demo", "--out", help="Where the demo's run directories go."),
    env: str = typer.Option("pendulum-m-l", "--env", help="Env of the demo."),
    methods: str = typer.Option("domino,tmcl", "--methods", help="Comma-separated methods, trained side by side."),
    preset: str = typer.Option("demo-learn", "--preset", help="Preset of the demo runs (demo-learn: `learn` at 4 iterations; the old demo: demo)."),
    seed: int = typer.Option(0, "--seed"),
    oracle_seeds: int = typer.Option(3, "--oracle-seeds", help="Oracle seeds SEED.. of the ceiling (the best of them per setting)."),
) -> None:
    """The README's main job: train DOMINO and a baseline on Pendulum-m-l, run the oracle (3 seeds: the ceiling is the
    best per setting) and random agents at the same planner budget, print the headline (test IQM first) and the table
    with normalised scores (also written to OUT/<env>/results.md), write plots."""
    try:
        from domino.experiments.demo import run_demo

        from domino import config as C

        names = [m.strip() for m in methods.split(",") if m.strip()]
        if not names:
            raise C.ConfigError(f"--methods {methods!r} names no method; give e.g. --methods domino,tmcl")
        C.check_seed(seed, "--seed")
        run_demo(_out_dir(out_), env, names, preset, seed, oracle_seeds)
    except _user_errors() as exc:
        _fail(exc)


@app.command()
def bench(
    only: Optional[str] = typer.Option(None, "--only", help="envs, planning, training, budget or ppo (default: envs and planning)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    quick: bool = typer.Option(False, "--quick", help="Fewer repetitions (noisier)."),
    run_dir: Optional[Path] = typer.Option(None, "--run", help="budget: also plan with this run directory's trained model."),
) -> None:
    """Speed benchmarks: env steps/s vs bare mj_step, and CEM planning vs the matmul floor; `--only training`: the
    model update's gradient step vs its matmul floor (vanilla, T-MCL, DOMINO at preset mujoco); `--only budget`:
    the oracle's return vs model evaluations per step for CEM and iCEM (writes runs/bench/budget/, --quick: budget-quick/)."""
    valid = ("envs", "planning", "training", "budget", "ppo")
    if only is not None and only not in valid:
        _fail(ValueError(f"unknown benchmark {only!r}; valid: {', '.join(valid)}"))
    import importlib

    quick_args = {"envs": {"steps": 300, "repeats": 1}, "planning": {"quick": True}, "training": {"quick": True},
                  "budget": {"quick": True}, "ppo": {"quick": True}}
    extra = {"envs": {}, "planning": {}, "training": {},
             "budget": {"run_dir": run_dir, "log": lambda m: typer.echo(m, err=True)}, "ppo": {}}
    results = {}
    for name in valid:
        if only == name or (only is None and name in ("envs", "planning")):  # the others (minutes) only when asked
            module = importlib.import_module(f"domino.bench.{name}")
            try:
                results[name] = module.run(**(quick_args[name] if quick else {}), **extra[name])
            except _user_errors() as exc:
                _fail(exc)
            if not as_json:
                typer.echo(module.format_table(results[name]))
    if as_json:
        typer.echo(json.dumps(results, indent=2, default=str))


@app.command()
def sweep(
    envs: Optional[str] = typer.Option(None, "--envs", help="Comma-separated env ids or aliases."),
    methods: Optional[str] = typer.Option(None, "--methods", help="Comma-separated methods; the reference agents oracle and random are valid too, and PPO: ppo (plain) or ppo+METHOD (PPO on the frozen encoder of the METHOD run of the same env and seed, OUT/<env>/METHOD-<preset>-s<seed>: a trial of this sweep, run first, or an existing finished run)."),
    seeds: Optional[str] = typer.Option(None, "--seeds", help="Seeds: 0-4, 0,2,5 or a mix (default 0)."),
    preset: Optional[str] = typer.Option(None, "--preset", help="Preset of every trial (default paper)."),
    set_: list[str] = typer.Option([], "--set", help="Override a config value of every model-based and reference trial, e.g. --set iterations=5 (repeatable)."),
    out_: Optional[str] = typer.Option(None, "--out", help="Root of the run directories, OUT/<env>/<method>-<preset>-s<seed> (default runs); PPO: OUT/<env>/ppo[+METHOD]-<ppo preset>-s<seed>."),
    ppo_preset: Optional[str] = typer.Option(None, "--ppo-preset", help=f"PPO preset of the ppo trials: {_one_of(list_ppo_presets())} (default: --preset where that is one of them, else fast)."),
    ppo_set: list[str] = typer.Option([], "--ppo-set", help="Override a PPO config value of every ppo trial, e.g. --ppo-set total_steps=100000 (repeatable)."),
    encoder_preset: Optional[str] = typer.Option(None, "--encoder-preset", help="ppo+METHOD: the preset of the encoder run (default --preset)."),
    encoder_seed: Optional[int] = typer.Option(None, "--encoder-seed", help="ppo+METHOD: the seed of the encoder run (default: the PPO trial's seed)."),
    encoder_root: Optional[Path] = typer.Option(None, "--encoder-root", help="ppo+METHOD: the root of the encoder runs, ROOT/<env>/METHOD-<preset>-s<seed> (default OUT)."),
    address: Optional[str] = typer.Option(None, "--address", help="An existing Ray cluster (HOST:PORT, ray://HOST:PORT or auto); default: an embedded local Ray sized to this machine."),
    max_concurrent: Optional[int] = typer.Option(None, "--max-concurrent", help="Trials at a time (default: as many as the CPUs allow, trials x torch_threads <= CPUs)."),
    max_failures: Optional[int] = typer.Option(None, "--max-failures", help="Retries of a failed trial, each resuming its run directory (default 2)."),
    config: Optional[Path] = typer.Option(None, "--config", help="A sweep YAML (envs, methods, variants, seeds, preset, set, out, ppo_preset, ppo_set, encoder_preset, encoder_seed, encoder_root, ...); options given here override it."),
    make_report: bool = typer.Option(False, "--report", help="Write results.md and the plots (`domino report OUT`) after the sweep."),
) -> None:
    """Train every (env, method, seed) as a Ray Tune trial, one run directory each; rerunning skips finished
    trials and resumes unfinished ones from their checkpoints. PPO trials (ppo, ppo+METHOD) run like
    `domino train-ppo`; a ppo+METHOD trial whose encoder run is a trial of the same sweep runs after it."""
    try:
        from domino import config as C
        from domino.experiments.sweep import SweepError, load_sweep_file, run_sweep

        spec = load_sweep_file(config) if config is not None else {}
        overrides = {**spec.get("set", {}), **C.parse_overrides(set_)}
        envs_ = envs if envs is not None else spec.get("envs")
        methods_ = methods if methods is not None else spec.get("methods")
        if not envs_ or not methods_:
            raise C.ConfigError("--envs and --methods are required (or --config FILE that gives them)")
        root = _out_dir(out_) if out_ is not None else _out_dir(spec.get("out", "runs"), "out (sweep config)" if "out" in spec else "--out")
        try:
            run_sweep(envs_, methods_, seeds if seeds is not None else spec.get("seeds", 0),
                      preset if preset is not None else str(spec.get("preset", "paper")), overrides, root,
                      address=address, log=lambda m: typer.echo(m, err=True),
                      max_concurrent=max_concurrent if max_concurrent is not None else spec.get("max_concurrent"),
                      max_failures=max_failures if max_failures is not None else int(spec.get("max_failures", 2)),
                      ppo_preset=ppo_preset if ppo_preset is not None else spec.get("ppo_preset"),
                      ppo_overrides={**spec.get("ppo_set", {}), **C.parse_overrides(ppo_set)},
                      encoder_preset=encoder_preset if encoder_preset is not None else spec.get("encoder_preset"),
                      encoder_seed=encoder_seed if encoder_seed is not None else spec.get("encoder_seed"),
                      encoder_root=encoder_root if encoder_root is not None else spec.get("encoder_root"))
        except SweepError as exc:  # trials that failed after every retry (1), or Ctrl-C (130)
            from domino.experiments.sweep import SweepInterrupted

            typer.echo(f"error: {str(exc).strip().splitlines()[0]}", err=True)
            raise typer.Exit(130 if isinstance(exc, SweepInterrupted) else 1)
        typer.echo(f"runs: {root}")
        if make_report:
            from domino.experiments.report import report as write_report

            typer.echo(write_report(root))
        else:
            typer.echo(f"report: domino report {root}")
    except _user_errors() as exc:
        _fail(exc)


@app.command("train-ppo")
def train_ppo(
    env: Optional[str] = typer.Option(None, "--env", help="Env id or alias."),
    encoder: Optional[Path] = typer.Option(None, "--encoder", help="A `domino train` run directory of the same env whose encoder conditions π and V (frozen); left out: plain PPO."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Total env steps (default: the preset's; paper: 5M MuJoCo, 0.5M CartPole/Pendulum)."),
    preset: str = typer.Option("paper", "--preset", help=f"PPO preset: {_one_of(list_ppo_presets())}."),
    seed: int = typer.Option(0, "--seed", help="Seed of everything in the run, 0 to 2**31-1."),
    out_: Optional[str] = typer.Option(None, "--out", help="Run directory (default runs/<env>/<method>-<preset>-s<seed>, method ppo or ppo+<encoder method>)."),
    set_: list[str] = typer.Option([], "--set", help="Override a PPO config value, e.g. --set objective=adaptive_kl or --set eval.every_steps=20000 (repeatable)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show progress."),
    restart: bool = typer.Option(False, "--restart", help="Delete the run directory's metrics and checkpoint and start over (config.yaml must match)."),
) -> None:
    """PPO on the train split with a frozen context encoder (Algorithm 2); re-running on a run directory resumes it."""
    try:
        from domino import config as C
        from domino.training import ppo

        C.check_seed(seed, "--seed")
        out = _out_dir(out_)
        if env is None and encoder is None and out is not None and (out / "config.yaml").exists():
            cfg = ppo.load_ppo_config(out)  # resume with the saved config; --steps may extend it
            if set_:
                raise C.ConfigError("--set cannot change an existing run (only --steps can); start a new run directory")
            if steps is not None:
                cfg.total_steps = int(steps)
                ppo.validate_ppo(cfg)
        else:
            if env is None:
                raise C.ConfigError("--env is required (or --out of an existing PPO run directory to resume)")
            cfg = ppo.build_ppo_config(env, preset, seed, C.parse_overrides(set_), encoder=encoder, steps=steps)
        from domino.envs import env_info

        out = out or _out_dir(str(Path("runs") / run_name(env_info(cfg.env).alias, cfg.method, cfg.preset, cfg.seed)))
        records = ppo.train_ppo(cfg, out, progress=progress, log=lambda m: typer.echo(m, err=True), restart=restart)
    except _user_errors() as exc:
        _fail(exc)
    last = records[-1]
    fmt = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
    typer.echo(f"{out}: iteration {last['iteration']}, {last['env_steps']} env steps, test_return {fmt(last['test_return'])}, "
               f"train_return {fmt(last['train_return'])}")


@app.command()
def visualize(
    run_dir: Path = typer.Argument(..., help="A run directory made by `domino train` (a method with a context)."),
    out_: Optional[str] = typer.Option(None, "--out", help="Where the PNGs, visualize.json and visualize.md go (default RUN_DIR/visualize)."),
    policy: str = typer.Option("agent", "--policy", help="agent (the run's CEM-MPC agent on its trained model) or random (uniform actions, faster)."),
    episode_length: int = typer.Option(100, "--episode-length", help="Steps per collected episode."),
    episodes: int = typer.Option(4, "--episodes", help="Episodes per F.2 setting (5 settings)."),
    sweep_episodes: int = typer.Option(2, "--sweep-episodes", help="Episodes per value of the F.1 one-confounder sweeps."),
    max_values: int = typer.Option(7, "--max-values", help="At most this many values per F.1 sweep."),
    tsne: bool = typer.Option(True, "--tsne/--no-tsne", help="Also embed with t-SNE (slower than PCA)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the episodes, the planner and the embeddings."),
) -> None:
    """What the contexts encode (appendix F): t-SNE/PCA of the contexts under 5 confounder settings, each c_i
    against one varied confounder, the probe R² matrix c_i x confounder and the DCI disentanglement score."""
    try:
        from domino.experiments.visualize import run_visualize

        out = _out_dir(out_) if out_ is not None else (_out_dir(str(run_dir / VISUALIZE)) if run_dir.is_dir() else None)
        payload = run_visualize(run_dir, out, policy, episode_length, episodes, sweep_episodes, max_values,
                                tsne=tsne, seed=seed, log=lambda m: typer.echo(m, err=True))
    except _user_errors() as exc:
        _fail(exc)
    from domino.experiments.visualize import markdown as vis_markdown

    typer.echo(vis_markdown(payload))
    typer.echo(f"wrote {payload['out']}/visualize.json, visualize.md, " + ", ".join(payload["figures"]))


@app.command()
def theory(
    out_: str = typer.Option("runs/theory", "--out", help="Where theory.json, theory.md and theory.png go."),
    values: str = typer.Option("16,16,16", "--values", help="Values per confounder, comma-separated (N = their count); I(u_i; T) = log M_i."),
    max_k: int = typer.Option(1024, "--max-k", help="K = 2, 4, ... up to this."),
    batch: int = typer.Option(512, "--batch", help="Monte-Carlo query sets per K."),
    seed: int = typer.Option(0, "--seed"),
) -> None:
    """Appendix A in numbers: InfoNCE of one entangled context vs N decomposed contexts as K grows, optimal
    critic (closed form, checked by Monte Carlo through info_nce), against the true MI and the log K ceilings."""
    try:
        from domino.experiments.theory import markdown as th_markdown, run_theory

        try:
            sizes = [int(v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise ValueError(f"malformed --values {values!r}; expected e.g. 16,16,16") from None
        if max_k < 2:
            raise ValueError(f"--max-k must be >= 2, got {max_k}")
        ks = [2**j for j in range(1, max_k.bit_length())]  # powers of 2 up to max_k
        out = _out_dir(out_)
        payload = run_theory(out, sizes, ks, batch, seed)
    except _user_errors() as exc:
        _fail(exc)
    typer.echo(th_markdown(payload))
    typer.echo(f"wrote {out}/theory.json, theory.md, theory.png")


class _Interrupted(BaseException):
    """Ctrl-C or SIGTERM, raised past click's own KeyboardInterrupt handling (which would print "Aborted!" and exit 1)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@app.command()
def modelbench(
    env: Optional[str] = typer.Option(None, "--env", help="Env id or alias (default with --data: the run's env)."),
    methods: str = typer.Option("vanilla,cadm,tmcl,mino,domino,oracle-context", "--methods", help="Comma-separated model methods."),
    seeds: str = typer.Option("0-2", "--seeds", help="Seeds: 0-2, 0,2,5 or a mix (model init and training draws)."),
    preset: str = typer.Option("fast", "--preset", help="Preset of every method's model."),
    set_: list[str] = typer.Option([], "--set", help="Override a config value of every method, e.g. --set model.epochs=50 (repeatable)."),
    data: Optional[Path] = typer.Option(None, "--data", help="Train on this run directory's buffer/ instead of the generated train set."),
    out_: Optional[str] = typer.Option(None, "--out", help="Where modelbench.{json,md,png} go (default runs/modelbench/<env>)."),
    episodes: int = typer.Option(60, "--episodes", help="Generated train-split episodes for training."),
    episode_length: int = typer.Option(200, "--episode-length", help="Steps per generated episode."),
    test_episodes: int = typer.Option(4, "--test-episodes", help="Episodes per test setting."),
    heldout_episodes: int = typer.Option(16, "--heldout-episodes", help="Held-out train-split episodes (the train-settings row)."),
    settings: str = typer.Option("corners", "--settings", help="Test settings: corners or grid."),
    data_seed: int = typer.Option(0, "--data-seed", help="Seed of the generated datasets."),
    episodes_per_setting: int = typer.Option(1, "--episodes-per-setting", help="Train data: each drawn train setting holds K episodes (1: a fresh draw per episode, as the loop collects)."),
    cache: Path = typer.Option(Path("runs/modelbench/_data"), "--cache", help="Cache of the generated datasets."),
    jobs: Optional[int] = typer.Option(None, "--jobs", help="Processes in parallel, one torch thread each (default min(2, CPUs))."),
    calls: int = typer.Option(2, "--calls", help="Split model.epochs into K train() calls (the first is the multiple-choice warm-up)."),
    fresh: bool = typer.Option(False, "--fresh", help="Retrain every (method, seed); by default the results already in OUT/jobs/ with the same data, config and budget are reused (a killed run resumes, more seeds train only the new ones)."),
) -> None:
    """Offline world-model benchmark: every method trained on the same fixed data with the same budget;
    one-step / k-step / NLL per test setting, context probes and encoder gradient norms."""
    try:
        from domino import config as C
        from domino.experiments.modelbench import parse_methods, parse_seeds, run_modelbench

        if jobs is not None and jobs < 1:
            raise C.ConfigError(f"--jobs must be >= 1, got {jobs}")
        out = _out_dir(out_)
        payload = run_modelbench(
            env, parse_methods(methods), parse_seeds(seeds), preset, C.parse_overrides(set_), data, out,
            episodes, episode_length, test_episodes, heldout_episodes, settings, data_seed, cache, jobs, calls,
            episodes_per_setting=episodes_per_setting, log=lambda m: typer.echo(m, err=True), reuse=not fresh,
        )
    except _user_errors() as exc:
        _fail(exc)
    from domino.experiments.modelbench import markdown

    typer.echo(markdown(payload))
    typer.echo(f"wrote {payload['out']}/modelbench.json, modelbench.md, modelbench.png")


def main() -> None:
    import signal

    def on_signal(signum, frame) -> None:  # noqa: ARG001
        raise _Interrupted(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)  # `kill PID`, a scheduler's stop: the same message, exit 128 + 15
    try:
        app(prog_name="domino")
    except _Interrupted as exc:
        typer.echo("\ninterrupted; rerun the same command to resume", err=True)
        sys.exit(128 + exc.signum)  # 130 (SIGINT) or 143 (SIGTERM)


if __name__ == "__main__":
    sys.exit(main())
