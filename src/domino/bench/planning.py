"""Planning speed: one CEM-MPC step through the WorldModel at the paper's sizes vs a plain matmul floor.

The FLOOR is the same number of MLP forward passes (T·iterations calls over all E·B·population·P/E
rows, the same weights and shapes, the same precision) as one bare batched-matmul chain
(``baddbmm`` + SiLU per layer, one head's output layer), without any planner logic (no sampling,
normalisation, rewards or CEM refits). The ratio plan / floor in the same run is the number to
read: the machine is shared, so absolute times are noisy (the process-CPU-time ratio is reported too;
it is less sensitive to other processes, but counts OpenMP spin-waiting).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from domino.envs import get_model_spec, get_reward_fn
from domino.methods import model_config
from domino.models.world_model import WorldModel
from domino.planning import CEMConfig, MPCAgent, matmul_precision, sample_candidates
from domino.planning.search import sequences_per_iteration

ENV_ID = "domino/HalfCheetah-m-d-v0"

# smaller planners timed on the same model and particles (eager, the first precision): the fast preset's CEM
# and the iCEM the budget curve (domino.bench.budget) recommends for it
FAST_PLANNERS: tuple[dict[str, Any], ...] = (
    {"kind": "cem", "population": 64, "horizon": 15, "iterations": 3, "elites": 8},
    {"kind": "icem", "population": 64, "horizon": 15, "iterations": 3, "elites": 8, "noise_beta": 0.25},
)


@dataclass
class _Setup:
    model: Any
    obs_dim: int
    act_dim: int
    reward_fn: Any


def _world_model(seed: int, **overrides: Any) -> _Setup:
    """The paper-sized DOMINO world model (E 5 × 4×200 SiLU, 3 heads, N = 2 contexts of 10) for HalfCheetah."""
    obs_dim, act_dim = 18, 6
    wm = WorldModel(model_config("domino", **overrides), obs_dim, act_dim, get_model_spec(ENV_ID),
                    generator=torch.Generator().manual_seed(seed))
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(4096, obs_dim, generator=g)
    act = torch.rand(4096, act_dim, generator=g) * 2 - 1
    nxt = obs + torch.randn(4096, obs_dim, generator=g)
    wm.fit_normalizers(obs, act, nxt, nxt - obs)  # O(1) states and steps, as HalfCheetah's, so rewards depend on the model
    wm.eval()
    return _Setup(wm, obs_dim, act_dim, get_reward_fn(ENV_ID))


def ensemble_flops_per_row(ensemble: Any, heads: int = 1) -> int:
    """FLOPs of one member's forward row of an ensemble MLP with ``heads`` output heads (the context part is per
    env, not counted)."""
    dims = [ensemble.in_dim] + [ensemble.hidden_size] * len(ensemble.weights)
    return 2 * (sum(a * b for a, b in zip(dims[:-1], dims[1:])) + ensemble.hidden_size * heads * 2 * ensemble.out_dim)


def flops_per_row(model: Any) -> int:
    """FLOPs of one forward row of the prediction MLP (one head: the planner's selected head)."""
    return ensemble_flops_per_row(model.forward_model)


def matmul_floor_ms(model: Any, rows: int, calls: int, precision: str, repeats: int) -> tuple[float, float]:
    """Best-of-``repeats`` (wall ms, process-CPU ms) of ``calls`` bare matmul-chain forwards over [E, rows, in].

    ``rows`` is per member (B · population · P/E); "bf16" runs the chain under bfloat16 autocast.
    """
    ens = model.forward_model
    e = ens.ensemble_size
    w_in = ens.weights[0][:, : ens.in_dim].detach().contiguous()  # [E, in, H]
    layers = [(ens.biases[0].detach(), w_in)] + [(b.detach(), w.detach()) for w, b in zip(ens.weights[1:], ens.biases[1:])]
    w_out, b_out = ens.out_weight[:, 0].detach().contiguous(), ens.out_bias[:, 0].detach()  # [E, H, 2o], [E, 1, 2o]
    x = torch.randn(e, rows, ens.in_dim)
    best, best_cpu = float("inf"), float("inf")
    autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")
    with torch.inference_mode(), matmul_precision(precision), autocast:
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(calls):
                h = x
                for b, w in layers:
                    h = F.silu(torch.baddbmm(b, h, w), inplace=True)
                torch.baddbmm(b_out, h, w_out)
            best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return 1e3 * best, 1e3 * best_cpu


def _agent(setup: _Setup, cem: CEMConfig, num_envs: int, particles: int, precision: str, compile: bool,
           seed: int) -> MPCAgent:
    agent = MPCAgent(setup.model, setup.reward_fn, None, cem, num_envs=num_envs, act_dim=setup.act_dim,
                     particles=particles, seed=seed, precision=precision, compile=compile)
    rng = np.random.default_rng(seed)
    for _ in range(setup.model.history):  # a full history window and recent transitions: real contexts and heads
        obs = rng.normal(size=(num_envs, setup.obs_dim)).astype(np.float32)
        agent.observe(obs, rng.uniform(-1, 1, (num_envs, setup.act_dim)).astype(np.float32),
                      obs + 0.1 * rng.normal(size=obs.shape).astype(np.float32))
    return agent


def _warm_up(agent: MPCAgent, obs: np.ndarray, cem: CEMConfig) -> float:
    """Run the imagined step at the planning shapes once (this is when torch.compile compiles); seconds."""
    t0 = time.perf_counter()
    acts = torch.zeros(agent.num_envs, cem.population, 2, agent.act_dim)
    agent.imagined_returns(obs, acts)
    return time.perf_counter() - t0


def elite_agreement(agent: MPCAgent, obs: np.ndarray, cem: CEMConfig, seed: int, other: str = "medium") -> dict:
    """Fraction of shared elite indices between fp32 and ``other`` on the same candidates and the same noise."""
    g = torch.Generator().manual_seed(seed)
    mean = torch.zeros(agent.num_envs, cem.horizon, agent.act_dim)
    cand = sample_candidates(mean, torch.full_like(mean, cem.init_var), cem.population, -1.0, 1.0, g)
    scores, old = {}, agent.precision
    for prec in ("fp32", other):
        agent.precision = prec
        agent.generator.manual_seed(seed)  # the same particle noise
        scores[prec] = agent.imagined_returns(obs, cand)  # [B, P]
    agent.precision = old
    top = {p: s.topk(cem.elites, dim=1).indices for p, s in scores.items()}  # [B, K]
    shared = [len(set(a.tolist()) & set(b.tolist())) / cem.elites for a, b in zip(top["fp32"], top[other])]
    rel = ((scores[other] - scores["fp32"]).abs().max() / scores["fp32"].abs().max().clamp_min(1e-12)).item()
    return {"precision": other, "num_envs": agent.num_envs, "shared_elite_fraction": float(np.mean(shared)),
            "min_shared_elite_fraction": float(np.min(shared)), "max_rel_return_diff": rel}


def run(
    quick: bool = False,
    population: int = 200,
    horizon: int = 30,
    model_overrides: dict[str, Any] | None = None,
    num_envs: Sequence[int] = (1, 10),
    precisions: Sequence[str] = ("fp32", "medium", "bf16"),
    compile_modes: Sequence[bool] = (False, True),
    particles: int = 20,
    iterations: int | None = None,
    repeats: int = 2,
    threads: int = 2,
    seed: int = 0,
    fast_planners: Sequence[dict[str, Any]] = FAST_PLANNERS,
) -> dict:
    """Time one planning step per (B, precision, eager/compiled) and its matmul floor; see the module doc.

    ``quick`` plans with 1 CEM iteration instead of 5 (the floor does the same number of forwards,
    so the ratio stays meaningful; ms per step then covers one iteration). ``model_overrides`` change
    the world model's ModelConfig fields (the paper sizes are the defaults).
    """
    old_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        setup = _world_model(seed, **(model_overrides or {}))
        its = iterations if iterations is not None else (1 if quick else 5)
        cem = CEMConfig(population=population, horizon=horizon, iterations=its, elites=min(50, population))
        fpr = flops_per_row(setup.model)
        rows_results = [_paper_row(setup, cem, b, prec, comp, particles, repeats, seed, fpr)
                        for b in num_envs for prec in precisions for comp in compile_modes]
        fast_rows = [_fast_row(setup, CEMConfig(**spec), spec, b, particles, precisions[0], repeats, seed)
                     for b in num_envs for spec in fast_planners]
        agree = _agreement(setup, cem, max(num_envs), precisions, particles, seed)
        return {
            "env": ENV_ID, "obs_dim": setup.obs_dim, "act_dim": setup.act_dim, "threads": threads,
            "population": cem.population, "horizon": cem.horizon, "iterations": cem.iterations,
            "particles": particles, "ensemble_size": setup.model.ensemble_size, "flops_per_row": fpr,
            "rows": rows_results, "elite_agreement": agree, "torch": torch.__version__, "fast_rows": fast_rows,
        }
    finally:
        torch.set_num_threads(old_threads)


def _paper_row(setup: _Setup, cem: CEMConfig, b: int, prec: str, comp: bool, particles: int, repeats: int,
               seed: int, fpr: int) -> dict:
    """One (B, precision, eager/compiled) row of ``run``: the planning step beside its matmul floor."""
    obs = np.random.default_rng(seed).normal(size=(b, setup.obs_dim)).astype(np.float32)
    rows = b * cem.population * particles  # all members: E · B · population · P/E
    calls = cem.horizon * cem.iterations
    gflop = fpr * rows * calls / 1e9
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        agent = _agent(setup, cem, b, particles, prec, comp, seed)
        warm_s = _warm_up(agent, obs, cem)
        best = floor = best_cpu = floor_cpu = float("inf")
        for _ in range(repeats):  # alternate floor and plan, so that load drift hits both
            f_wall, f_cpu = matmul_floor_ms(setup.model, rows // setup.model.ensemble_size, calls, prec, 1)
            floor, floor_cpu = min(floor, f_wall), min(floor_cpu, f_cpu)
            c0 = time.process_time()
            agent.act(obs)
            best, best_cpu = min(best, agent.plan_ms), min(best_cpu, 1e3 * (time.process_time() - c0))
    return {
        "num_envs": b, "precision": prec, "compile": comp, "compiled": agent.compiled,
        "ms_per_plan": best, "ms_per_env_step": best / b, "floor_ms": floor,
        "ratio_to_floor": best / floor, "cpu_ms_per_plan": best_cpu, "floor_cpu_ms": floor_cpu,
        "cpu_ratio_to_floor": best_cpu / floor_cpu, "gflop_per_env": gflop / b,
        "gflops_achieved": gflop / (best / 1e3), "warmup_s": warm_s,
        "warnings": [str(w.message)[:200] for w in caught],
    }


def _fast_row(setup: _Setup, fcfg: CEMConfig, spec: dict[str, Any], b: int, particles: int, precision: str,
              repeats: int, seed: int) -> dict:
    """One smaller planner of ``run`` (``FAST_PLANNERS``), eager, at its steady state, beside its floor."""
    obs = np.random.default_rng(seed).normal(size=(b, setup.obs_dim)).astype(np.float32)
    agent = _agent(setup, fcfg, b, particles, precision, False, seed)
    _warm_up(agent, obs, fcfg)
    agent.act(obs)  # the first step of an episode: from the second on iCEM re-scores its kept elites
    per_it = sequences_per_iteration(fcfg)  # steady state: the step timed below is not the episode's first
    best = best_cpu = floor = float("inf")
    for _ in range(repeats):  # alternate with the floor, as above
        f_wall = sum(matmul_floor_ms(setup.model, b * n * particles // setup.model.ensemble_size, fcfg.horizon,
                               precision, 1)[0] for n in per_it)
        floor = min(floor, f_wall)
        c0 = time.process_time()
        agent.act(obs)
        best, best_cpu = min(best, agent.plan_ms), min(best_cpu, 1e3 * (time.process_time() - c0))
    seqs = sum(per_it)
    return {
        "num_envs": b, "precision": precision, **spec, "sequences_per_step": seqs,
        "evaluations_per_step": seqs * fcfg.horizon * particles, "ms_per_plan": best,
        "ms_per_env_step": best / b, "cpu_ms_per_plan": best_cpu, "floor_ms": floor,
        "ratio_to_floor": best / floor,
    }


def _agreement(setup: _Setup, cem: CEMConfig, agree_b: int, precisions: Sequence[str], particles: int,
               seed: int) -> list[dict]:
    """``elite_agreement`` of fp32 with every other precision, with the reward and with a model-only objective."""
    agree_obs = np.random.default_rng(seed + 1).normal(size=(agree_b, setup.obs_dim)).astype(np.float32)
    model_only = _Setup(setup.model, setup.obs_dim, setup.act_dim, lambda s, a, s2: s2[..., 0])
    agree = []
    for other in [p for p in precisions if p != "fp32"]:
        for name, st in (("reward", setup), ("model_only", model_only)):
            row = elite_agreement(_agent(st, cem, agree_b, particles, "fp32", False, seed), agree_obs, cem, seed, other)
            agree.append({"objective": name, **row})
    return agree


def format_table(result: dict) -> str:
    """A plain-text table of :func:`run`'s result."""
    head = (f"CEM planning, {result['env']} (obs {result['obs_dim']}, act {result['act_dim']}): "
            f"{result['population']} cand × {result['horizon']} steps × {result['iterations']} it × "
            f"{result['particles']} particles, E {result['ensemble_size']}, {result['threads']} threads")
    lines = [head, f"{'B':>3} {'precision':>9} {'mode':>8} {'ms/plan':>10} {'ms/env-step':>12} {'floor ms':>10} "
             f"{'ratio':>6} {'cpu ratio':>9} {'GFLOP/env':>10} {'GFLOP/s':>8} {'warm s':>7}"]
    for r in result["rows"]:
        mode = "compiled" if r["compiled"] else ("eager*" if r["compile"] else "eager")
        lines.append(f"{r['num_envs']:>3} {r['precision']:>9} {mode:>8} {r['ms_per_plan']:>10.1f} "
                     f"{r['ms_per_env_step']:>12.1f} {r['floor_ms']:>10.1f} {r['ratio_to_floor']:>6.2f} "
                     f"{r['cpu_ratio_to_floor']:>9.2f} "
                     f"{r['gflop_per_env']:>10.1f} {r['gflops_achieved']:>8.1f} {r['warmup_s']:>7.1f}")
    for a in result["elite_agreement"]:
        lines.append(f"elites fp32 vs {a['precision']:>6} ({a['objective']:>10}, B = {a['num_envs']}, same candidates "
                     f"and noise): {100 * a['shared_elite_fraction']:.1f}% shared (min "
                     f"{100 * a['min_shared_elite_fraction']:.1f}%), max rel. return diff {a['max_rel_return_diff']:.1e}")
    for r in result.get("fast_rows", []):
        lines.append(f"{r['kind']:>4} {r['population']}×{r['horizon']}×{r['iterations']} K{r['elites']} (B = {r['num_envs']}, "
                     f"{r['precision']} eager, {result['particles']} particles): {r['evaluations_per_step']:,} model "
                     f"evaluations per env step, {r['ms_per_plan']:.1f} ms/plan, {r['ms_per_env_step']:.1f} ms/env-step, "
                     f"{r.get('ratio_to_floor', float('nan')):.2f}x its floor "
                     f"(process CPU {r.get('cpu_ms_per_plan', float('nan')):.1f} ms/plan)")
    if any(r["compile"] and not r["compiled"] for r in result["rows"]):
        lines.append("eager* = compile requested but fell back to eager (see warnings in the JSON)")
    return "\n".join(lines)
