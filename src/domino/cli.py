"""The ``domino`` command: envs, train, evaluate, demo, bench."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="DOMINO: decomposed mutual-information context learning for meta-RL under multiple confounders.",
    pretty_exceptions_enable=False,
)


def _fail(exc: BaseException) -> None:
    """One clear line on stderr and a non-zero exit (never a traceback for bad input)."""
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(2)


def _user_errors() -> tuple[type[BaseException], ...]:
    from domino.config import ConfigError
    from domino.envs import ConfounderError, UnknownEnvError
    from domino.training.loop import RunDirError

    return (ConfigError, ConfounderError, UnknownEnvError, RunDirError, FloatingPointError, ValueError, FileNotFoundError)


@app.command()
def envs(as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table.")) -> None:
    """List every env: id, obs/action dims, step limit, confounders and their train/test sets."""
    from domino.envs.registry import describe_all

    rows = describe_all()
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table("id (alias)", "obs", "act", "steps", "confounder", "train", "test")
    for r in rows:
        for i, name in enumerate(r["confounders"]):
            fmt = lambda vals: ", ".join(f"{v:g}" for v in vals)  # noqa: E731
            head = (f"{r['id']} ({r['alias']})", str(r["obs_dim"]), str(r["act_dim"]), str(r["max_episode_steps"])) if i == 0 else ("",) * 4
            table.add_row(*head, name, fmt(r["splits"]["train"][name]), fmt(r["splits"]["test"][name]))
    Console(width=None if sys.stdout.isatty() else 200).print(table)


@app.command()
def train(
    env: Optional[str] = typer.Option(None, "--env", help="Env id (domino/Pendulum-m-l-v0) or alias (pendulum-m-l)."),
    method: Optional[str] = typer.Option(None, "--method", help="domino, mino, tmcl, cadm or vanilla."),
    preset: str = typer.Option("paper", "--preset", help="paper, reference-code, fast, demo or smoke."),
    seed: int = typer.Option(0, "--seed", help="Seed of everything in the run."),
    out: Optional[Path] = typer.Option(None, "--out", help="Run directory (default runs/<env>/<method>-<preset>-s<seed>)."),
    set_: list[str] = typer.Option([], "--set", help="Override a config value, e.g. --set planner.horizon=20 (repeatable)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Train a method with the model-based loop (Algorithm 1); re-running on a run directory resumes it."""
    try:
        from domino import config as C
        from domino.training.loop import load_run_config, train as run_train

        if env is None and method is None and out is not None and (out / "config.yaml").exists():
            cfg = load_run_config(out)  # resume with the saved config
        else:
            if env is None or method is None:
                raise C.ConfigError("--env and --method are required (or --out of an existing run directory to resume)")
            cfg = C.build_config(env, method, preset, seed, C.parse_overrides(set_))
        from domino.envs import env_info

        out = out or Path("runs") / env_info(cfg.env).alias / f"{cfg.method}-{cfg.preset}-s{cfg.seed}"
        records = run_train(cfg, out, progress=progress, log=lambda m: typer.echo(m, err=True))
    except _user_errors() as exc:
        _fail(exc)
    last = records[-1]
    typer.echo(f"{out}: iteration {last['iteration']}, test_return {last['test_return']:.2f}, "
               f"train_return {last['train_return']:.2f}, pred_error_test {last['pred_error_test']:.4g}")


@app.command()
def evaluate(
    run_dir: Path = typer.Argument(..., help="A run directory made by `domino train`."),
    split: str = typer.Option("test", "--split", help="test (unseen confounders) or train."),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="Episodes per setting (default: the run's eval setting)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """Evaluate a run's last checkpoint: mean return per confounder setting of a split."""
    try:
        from domino.training.loop import evaluate_run

        result = evaluate_run(run_dir, split, episodes)
    except _user_errors() as exc:
        _fail(exc)
    if as_json:
        typer.echo(json.dumps(result, indent=2))
        return
    typer.echo(f"{result['method']} on {result['env']} ({result['split']} split, iteration {result['iteration']}, "
               f"{result['episodes_per_setting']} episode(s) per setting)")
    for key, value in result["return_by_setting"].items():
        typer.echo(f"  {key:40s} {value:10.2f}")
    typer.echo(f"  {'mean':40s} {result['mean_return']:10.2f}   one-step pred error {result['pred_error']:.4g}")


@app.command()
def report(
    root: Path = typer.Argument(..., help="A folder of run directories (any depth)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Where results.md and the PNGs go (default: ROOT)."),
) -> None:
    """results.md + learning-curve PNGs from run directories, grouped by env and method (mean ± std over seeds)."""
    try:
        from domino.experiments.report import report as make_report

        typer.echo(make_report(root, out))
    except _user_errors() as exc:
        _fail(exc)


@app.command()
def demo(
    out: Path = typer.Option(Path("runs/demo"), "--out", help="Where the demo's run directories go."),
    env: str = typer.Option("pendulum-m-l", "--env", help="Env of the demo."),
    methods: str = typer.Option("domino,tmcl", "--methods", help="Comma-separated methods, trained side by side."),
    preset: str = typer.Option("demo", "--preset", help="Preset of the demo runs."),
    seed: int = typer.Option(0, "--seed"),
) -> None:
    """The README's main job: train DOMINO and a baseline on Pendulum-m-l, print test returns, write plots."""
    try:
        from domino.experiments.demo import run_demo

        run_demo(out, env, [m.strip() for m in methods.split(",") if m.strip()], preset, seed)
    except _user_errors() as exc:
        _fail(exc)


@app.command()
def bench(
    only: Optional[str] = typer.Option(None, "--only", help="envs or planning (default: both)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
    quick: bool = typer.Option(False, "--quick", help="Fewer repetitions (noisier)."),
) -> None:
    """Speed benchmarks: env steps/s vs bare mj_step, and CEM planning vs the matmul floor."""
    valid = ("envs", "planning")
    if only is not None and only not in valid:
        _fail(ValueError(f"unknown benchmark {only!r}; valid: {', '.join(valid)}"))
    import importlib

    quick_args = {"envs": {"steps": 300, "repeats": 1}, "planning": {"quick": True}}
    results = {}
    for name in valid:
        if only in (None, name):
            module = importlib.import_module(f"domino.bench.{name}")
            results[name] = module.run(**(quick_args[name] if quick else {}))
            if not as_json:
                typer.echo(module.format_table(results[name]))
    if as_json:
        typer.echo(json.dumps(results, indent=2, default=str))


def main() -> None:
    app(prog_name="domino")


if __name__ == "__main__":
    sys.exit(main())
