"""iCEM (coloured noise, population decay, kept/shifted elites, execute-best), the one `plan` entry point,
the propagation modes of the MPC agent, the planner config's validation and the budget benchmark."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import domino.envs  # noqa: F401  (registers domino/*-v0)
from domino import config as C
from domino.planning import CEMConfig, MPCAgent, cem_plan
from domino.planning.search import evaluations_per_step, plan, reset_state, shift_state
from domino.planning.icem import EliteState, coloured_noise, icem_populations, kept_count

PENDULUM = "domino/Pendulum-m-l-v0"


def _quadratic(target: torch.Tensor):
    return lambda x: -((x - target[:, None]) ** 2).sum(dim=(2, 3))  # [B, P, T, A] -> [B, P]


# -- the search -----------------------------------------------------------------------------------
def test_icem_finds_quadratic_optimum_with_a_quarter_of_cems_samples():
    """The CEM test's problem (a* per env and per step, white in time) with β = 0 (white noise fits a
    white target): 1811 samples per env, under a quarter of the CEM test's 300 × 25 = 7500. Tolerance for
    every seed: RMS error < 0.03 and max |a − a*| < 0.15 (CEM at 7500 samples: RMS 0.002-0.02, max
    0.02-0.11 over seeds 0-9); CEM at the same quarter budget (75 × 25, 8 elites) misses it (max 0.25-0.3)."""
    b, t, a = 4, 6, 3
    target = torch.rand(b, t, a, generator=torch.Generator().manual_seed(0)) * 1.6 - 0.8
    f = _quadratic(target)
    cem = CEMConfig(population=300, horizon=t, iterations=25, elites=30)
    cem_quarter = CEMConfig(population=75, horizon=t, iterations=25, elites=8)
    icem = CEMConfig(population=240, horizon=t, iterations=25, elites=24, kind="icem", noise_beta=0.0)
    assert evaluations_per_step(icem, steady=False) == 1811 <= evaluations_per_step(cem) / 4
    assert evaluations_per_step(cem_quarter) == evaluations_per_step(cem) / 4
    for seed in range(5):
        res = plan(f, torch.zeros(b, t, a), icem, torch.Generator().manual_seed(seed))
        assert res.evaluations == 1811
        err = res.action - target
        assert float(err.abs().max()) < 0.15 and float(err.pow(2).mean().sqrt()) < 0.03, seed
        quarter = cem_plan(f, torch.zeros(b, t, a), cem_quarter, torch.Generator().manual_seed(seed)) - target
        assert float(quarter.abs().max()) > 0.15 and float(quarter.pow(2).mean().sqrt()) > float(err.pow(2).mean().sqrt())


def test_coloured_noise_beats_full_cem_on_a_smooth_target():
    """a* constant in time per env (horizon 30): with the default β = 2, iCEM at a quarter of CEM's samples
    ends closer than CEM with all of them (measured max error: iCEM 0.12-0.18, CEM 0.51-0.56)."""
    b, t, a = 4, 30, 3
    const = (torch.rand(b, 1, a, generator=torch.Generator().manual_seed(1)) * 1.6 - 0.8).expand(b, t, a)
    f = _quadratic(const)
    cem = CEMConfig(population=300, horizon=t, iterations=25, elites=30)
    icem = CEMConfig(population=240, horizon=t, iterations=25, elites=24, kind="icem")
    assert icem.noise_beta == 2.0 and evaluations_per_step(icem, steady=False) <= evaluations_per_step(cem) / 4
    for seed in range(2):
        e_icem = float((plan(f, torch.zeros(b, t, a), icem, torch.Generator().manual_seed(seed)).action - const).abs().max())
        e_cem = float((cem_plan(f, torch.zeros(b, t, a), cem, torch.Generator().manual_seed(seed)) - const).abs().max())
        assert e_icem < 0.3 and e_icem < 0.5 * e_cem, (e_icem, e_cem)


@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0, 3.0])
@pytest.mark.parametrize("horizon", [64, 65])
def test_coloured_noise_spectrum_slope_and_unit_variance(beta, horizon):
    x = coloured_noise((4000, horizon, 2), beta, torch.Generator().manual_seed(0))  # [N, T, A]
    assert x.shape == (4000, horizon, 2)
    assert abs(float(x.var()) - 1.0) < 0.05  # normalised by the construction's exact std
    assert float((x.var(dim=(0, 2)) - 1.0).abs().max()) < 0.12  # ... at every step, not on average
    power = torch.fft.rfft(x.transpose(1, 2).double(), dim=-1).abs().pow(2).mean(dim=(0, 1))  # [F]
    k = torch.arange(1, horizon // 2 + 1)  # the nonzero frequencies
    slope = np.polyfit(np.log(k.numpy() / horizon), np.log(power[k].numpy()), 1)[0]
    assert abs(slope + beta) < 0.3, slope
    if beta > 0:  # the action dims are independent
        c = np.corrcoef(x[:, :, 0].reshape(-1).numpy(), x[:, :, 1].reshape(-1).numpy())[0, 1]
        assert abs(c) < 0.02


def test_coloured_noise_is_seeded_and_correlated_in_time():
    a = coloured_noise((500, 30, 1), 2.0, torch.Generator().manual_seed(3))
    assert torch.equal(a, coloured_noise((500, 30, 1), 2.0, torch.Generator().manual_seed(3)))
    lag1 = lambda x: float(torch.corrcoef(torch.stack([x[:, :-1].reshape(-1), x[:, 1:].reshape(-1)]))[0, 1])  # noqa: E731
    assert lag1(a) > 0.8 and abs(lag1(coloured_noise((500, 30, 1), 0.0, torch.Generator().manual_seed(3)))) < 0.05


def test_population_decay_and_kept_count():
    cfg = CEMConfig(population=40, horizon=30, iterations=3, elites=10, kind="icem")
    assert icem_populations(cfg) == [40, 32, 25] and kept_count(cfg) == 3
    assert evaluations_per_step(cfg) == 100 and evaluations_per_step(cfg, steady=False) == 97
    deep = CEMConfig(population=40, horizon=5, iterations=8, elites=10, kind="icem")
    assert icem_populations(deep) == [40, 32, 25, 20, 20, 20, 20, 20]  # floor 2·K
    assert icem_populations(CEMConfig(population=12, elites=10, iterations=3, kind="icem")) == [12, 12, 12]  # never > N
    assert kept_count(CEMConfig(population=8, elites=2, kind="icem")) == 1  # at least one
    assert kept_count(CEMConfig(population=8, elites=2, kind="icem", keep_elites=0.0)) == 0
    assert icem_populations(CEMConfig(population=50, elites=5, iterations=3, kind="icem", population_decay=1.0)) == [50] * 3


def test_kept_elites_never_lose_the_best():
    """With a fixed (deterministic) objective the best score is non-decreasing over the iterations of a
    call, and a second call given the first one's (unshifted) elites starts at least as high."""
    b, t, a = 3, 8, 2
    target = torch.rand(b, t, a, generator=torch.Generator().manual_seed(5)) * 2 - 1
    f = _quadratic(target)
    cfg = CEMConfig(population=16, horizon=t, iterations=6, elites=4, kind="icem", population_decay=1.5)
    g = torch.Generator().manual_seed(0)
    res = plan(f, torch.zeros(b, t, a), cfg, g)
    hist = torch.stack(res.best_by_iteration)  # [iterations, B]
    assert bool((hist[1:] >= hist[:-1]).all())
    assert torch.equal(res.best_return, hist[-1]) and torch.allclose(f(res.best[:, None])[:, 0], res.best_return)
    assert torch.equal(res.action, res.best)  # execute "auto" = best for iCEM
    last = res.best_return
    state = res.state
    assert isinstance(state, EliteState) and state.elites.shape == (b, kept_count(cfg), t, a)
    assert torch.equal(state.elites[:, 0], res.best)  # best first
    for _ in range(3):  # consecutive control steps with the same objective (no shift)
        nxt = plan(f, res.mean, cfg, g, state=state)
        hist = torch.stack(nxt.best_by_iteration)
        assert bool((hist[0] >= last).all()) and bool((hist[1:] >= hist[:-1]).all())
        assert nxt.evaluations == sum(icem_populations(cfg)) + kept_count(cfg)
        last, state, res = nxt.best_return, nxt.state, nxt
    # without kept elites a later iteration can lose the best: nothing carried either
    none = plan(f, torch.zeros(b, t, a), CEMConfig(population=16, horizon=t, iterations=6, elites=4, kind="icem",
                                                   keep_elites=0.0), torch.Generator().manual_seed(0))
    assert none.state is None


def test_shift_and_reset_of_the_carried_elites():
    elites = torch.arange(2 * 3 * 4 * 1, dtype=torch.float32).view(2, 3, 4, 1) / 100
    st = EliteState(elites, torch.ones(2, dtype=torch.bool))
    sh = shift_state(st)
    assert sh.shifted and torch.equal(sh.elites[:, :, :-1], elites[:, :, 1:])
    r = reset_state(sh, torch.tensor([False, True]))
    assert r.valid.tolist() == [True, False] and st.valid.tolist() == [True, True]  # not in place
    assert shift_state(None) is None and reset_state(None, torch.ones(2, dtype=torch.bool)) is None
    # a plan from the shifted state scores the carried elites of env 0 (last step redrawn), fresh rows for env 1
    seen = []

    def f(x):
        seen.append(x.clone())
        return -x.pow(2).sum(dim=(2, 3))

    cfg = CEMConfig(population=6, horizon=4, iterations=1, elites=3, kind="icem")  # M = 1
    plan(f, torch.zeros(2, 4, 1), cfg, torch.Generator().manual_seed(0), state=r)
    cand = seen[0]
    assert cand.shape == (2, 7, 4, 1)
    assert torch.equal(cand[0, 6, :-1], elites[0, 0, 1:]) and float(cand[0, 6, -1].abs()) <= 1.0
    assert not torch.equal(cand[1, 6, :-1], elites[1, 0, 1:])


def test_same_seed_same_plan():
    target = torch.rand(2, 10, 2, generator=torch.Generator().manual_seed(0)) - 0.5
    cfg = CEMConfig(population=20, horizon=10, iterations=3, elites=5, kind="icem")
    r1 = plan(_quadratic(target), torch.zeros(2, 10, 2), cfg, torch.Generator().manual_seed(7))
    r2 = plan(_quadratic(target), torch.zeros(2, 10, 2), cfg, torch.Generator().manual_seed(7))
    r3 = plan(_quadratic(target), torch.zeros(2, 10, 2), cfg, torch.Generator().manual_seed(8))
    assert torch.equal(r1.action, r2.action) and torch.equal(r1.mean, r2.mean) and torch.equal(r1.state.elites, r2.state.elites)
    assert not torch.equal(r1.action, r3.action)


def test_the_mean_is_a_candidate_on_the_last_iteration_and_the_box_is_respected():
    seen = []

    def f(x):
        seen.append(x.clone())
        return x.sum(dim=(2, 3))  # optimum on the upper bound

    init = torch.full((2, 5, 2), 0.3)
    cfg = CEMConfig(population=10, horizon=5, iterations=3, elites=3, kind="icem", init_var=4.0)
    res = plan(f, init, cfg, torch.Generator().manual_seed(0))
    assert len(seen) == 3 and all(float(x.min()) >= -1.0 and float(x.max()) <= 1.0 for x in seen)  # clipped
    assert float((seen[0] == 1.0).float().mean()) > 0.25  # clipping (not truncation): mass on the bound (P ≈ 0.36)
    assert not torch.equal(seen[0][:, 0], init)  # not the last iteration: candidate 0 is a sample
    assert float(res.best_return.min()) > 0.0
    seen.clear()
    plan(f, init, CEMConfig(population=10, horizon=5, iterations=1, elites=3, kind="icem"), torch.Generator().manual_seed(0))
    assert torch.equal(seen[0][:, 0], init) and not torch.equal(seen[0][:, 1], init)  # the last iteration: the mean


def test_execute_modes_and_cem_through_plan():
    target = torch.rand(2, 6, 1, generator=torch.Generator().manual_seed(0)) - 0.5
    f = _quadratic(target)
    cem = CEMConfig(population=30, horizon=6, iterations=3, elites=5)
    res = plan(f, torch.zeros(2, 6, 1), cem, torch.Generator().manual_seed(1))
    assert torch.equal(res.action, res.mean) and res.state is None and res.evaluations == 90
    assert torch.equal(res.mean, cem_plan(f, torch.zeros(2, 6, 1), cem, torch.Generator().manual_seed(1)))  # same search
    best = plan(f, torch.zeros(2, 6, 1), CEMConfig(population=30, horizon=6, iterations=3, elites=5, execute="best"),
                torch.Generator().manual_seed(1))
    assert torch.equal(best.action, best.best) and torch.equal(best.mean, res.mean)
    mean = plan(f, torch.zeros(2, 6, 1), CEMConfig(population=30, horizon=6, iterations=3, elites=5, kind="icem",
                                                   execute="mean"), torch.Generator().manual_seed(1))
    assert torch.equal(mean.action, mean.mean)


# -- validation -----------------------------------------------------------------------------------
BAD = [
    ({"noise_beta": -0.5}, r"noise_beta must be .*>= 0"),
    ({"keep_elites": 1.5}, r"keep_elites must be a fraction in \[0, 1\]"),
    ({"keep_elites": -0.1}, r"keep_elites must be a fraction in \[0, 1\]"),
    ({"population_decay": 0.9}, r"population_decay must be .*>= 1"),
    ({"kind": "mppi"}, r"kind must be one of cem, icem"),
    ({"execute": "first"}, r"execute must be one of auto, best, mean"),
]


@pytest.mark.parametrize("values,message", BAD)
def test_invalid_planner_values_are_refused_by_the_planner(values, message):
    with pytest.raises(ValueError, match=message):
        CEMConfig(**values)
    cfg = CEMConfig(population=8, horizon=3, iterations=1, elites=2, kind="icem")
    for k, v in values.items():
        setattr(cfg, k, v)  # changed after construction: plan() checks again
    with pytest.raises(ValueError, match=message):
        plan(lambda x: x.sum(dim=(2, 3)), torch.zeros(1, 3, 1), cfg)


@pytest.mark.parametrize("values,message", BAD + [({"propagation": "sample"}, r"propagation must be one of ts_inf, mean, average")])
def test_invalid_planner_values_are_refused_by_build_config(values, message):
    overrides = {f"planner.{k}": v for k, v in values.items()}
    with pytest.raises(C.ConfigError, match=f"planner.{message}"):
        C.build_config(PENDULUM, "domino", "smoke", overrides=overrides)


def test_icem_values_in_the_config():
    cfg = C.build_config(PENDULUM, "domino", "smoke", overrides={"planner.kind": "icem", "planner.noise_beta": 3,
                                                                 "planner.propagation": "mean"})
    opt = cfg.planner.optimizer
    assert opt.kind == "icem" and opt.noise_beta == 3.0 and isinstance(opt.noise_beta, float)
    assert C.from_dict(C.to_dict(cfg)) == cfg
    paper = C.build_config(PENDULUM, "domino", "paper").planner
    assert (paper.optimizer.kind, paper.optimizer.execute, paper.propagation) == ("cem", "auto", "ts_inf")  # the appendix's planner
    assert (paper.optimizer.noise_beta, paper.optimizer.population_decay, paper.optimizer.keep_elites) == (2.0, 1.25, 0.3)
    old = C.to_dict(C.build_config(PENDULUM, "domino", "smoke"))  # a config.yaml written before these keys existed
    for key in ("kind", "noise_beta", "population_decay", "keep_elites", "execute", "propagation"):
        old["planner"].pop(key)
    assert C.from_dict(old) == C.build_config(PENDULUM, "domino", "smoke")


# -- propagation modes ----------------------------------------------------------------------------
class LinearMembers:
    """next = obs + act + w_e (member offsets w_e), std σ; one head, no context."""

    num_heads, history, context_size = 1, 0, 0

    def __init__(self, offsets, sigma: float = 0.0):
        self.offsets = torch.tensor(offsets, dtype=torch.float32)
        self.ensemble_size, self.sigma = len(offsets), sigma
        self.shapes = []

    def encode(self, history):
        return torch.zeros(history.delta.shape[0], 0)

    def predict(self, obs, act, context, head):
        self.shapes.append(tuple(obs.shape))
        mean = obs + act[..., :1] + self.offsets[:, None, None, None]
        return mean, torch.full_like(mean, self.sigma)


def _agent(model, propagation, particles=8, **kw):
    cfg = CEMConfig(population=5, horizon=4, iterations=1, elites=1)
    return MPCAgent(model, lambda s, a, s2: s2[..., 0] ** 2, None, cfg, num_envs=2, act_dim=1, particles=particles,
                    propagation=propagation, **kw)


def test_mean_propagation_with_zero_std_equals_ts_inf():
    model = LinearMembers([0.0, 1.0, 3.0, -2.0], sigma=0.0)
    obs = np.array([[0.0], [1.0]], np.float32)
    acts = torch.linspace(-1, 1, 5).view(1, 5, 1, 1).expand(2, 5, 4, 1)
    ts = _agent(model, "ts_inf").imagined_returns(obs, acts)
    mean_agent = _agent(model, "mean", particles=3)  # particles is ignored: one rollout per member
    mean = mean_agent.imagined_returns(obs, acts)
    assert model.shapes[-1] == (4, 2, 5, 1) and mean_agent.evaluations_per_candidate_step == 4
    assert torch.allclose(mean, ts, atol=1e-5)
    # with noise, mean propagation ignores std (deterministic), ts_inf does not
    noisy = LinearMembers([0.0, 1.0, 3.0, -2.0], sigma=1.0)
    assert torch.allclose(_agent(noisy, "mean").imagined_returns(obs, acts), ts, atol=1e-5)
    assert not torch.allclose(_agent(noisy, "ts_inf").imagined_returns(obs, acts), ts, atol=1e-2)


def test_average_propagation_is_one_trajectory_of_the_members_mean():
    """Linear members: the averaged step is s + a + mean(w), so s_t = s0 + t·(a + w̄); score Σ_t s_t²."""
    offsets = [0.0, 1.0, 3.0, -2.0]
    model = LinearMembers(offsets, sigma=1.0)  # std is ignored
    obs = np.array([[0.0], [1.0]], np.float32)
    a_j = torch.linspace(-1, 1, 5)
    agent = _agent(model, "average")
    got = agent.imagined_returns(obs, a_j.view(1, 5, 1, 1).expand(2, 5, 4, 1))
    assert model.shapes[-1] == (4, 2, 5, 1) and agent.evaluations_per_candidate_step == 4  # E members on one state
    w_bar = sum(offsets) / len(offsets)  # 0.5
    t = torch.arange(1, 5, dtype=torch.float64)
    expected = torch.stack([((s0 + t[None] * (a_j.double()[:, None] + w_bar)) ** 2).sum(-1) for s0 in (0.0, 1.0)])
    assert torch.allclose(got.double(), expected, atol=1e-4)
    # and it is not the members' average score (TS-∞ with zero std): Σ_t E_e[s_t²] > Σ_t (E_e s_t)²
    ts = _agent(LinearMembers(offsets), "ts_inf").imagined_returns(obs, a_j.view(1, 5, 1, 1).expand(2, 5, 4, 1))
    assert bool((ts.double() > expected + 1.0).all())


def test_bad_propagation_and_particles():
    with pytest.raises(ValueError, match="propagation must be one of ts_inf, mean, average, got 'nope'"):
        _agent(LinearMembers([0.0, 1.0]), "nope")
    with pytest.raises(ValueError, match="multiple of ensemble_size"):
        _agent(LinearMembers([0.0, 1.0]), "ts_inf", particles=3)
    _agent(LinearMembers([0.0, 1.0]), "mean", particles=3)  # ignored for mean / average


# -- agents ---------------------------------------------------------------------------------------
def test_mpc_agent_with_icem_carries_elites_per_env_and_forgets_them_on_reset():
    model = LinearMembers([0.0], sigma=0.0)
    cfg = CEMConfig(population=12, horizon=4, iterations=2, elites=4, kind="icem")
    agent = MPCAgent(model, lambda s, a, s2: -(s2[..., 0] - 1.0) ** 2, None, cfg, num_envs=2, act_dim=1, particles=1)
    obs = np.zeros((2, 1), np.float32)
    a0 = agent.act(obs)
    assert np.allclose(a0, agent.last_plan.best[:, 0].numpy())  # executes the best sequence's first action
    st = agent._planner_state
    assert st.shifted and st.valid.tolist() == [True, True]
    assert torch.equal(st.elites[:, :, :-1], agent.last_plan.state.elites[:, :, 1:])
    agent.act(obs)
    assert agent.last_plan.evaluations == sum(icem_populations(cfg)) + kept_count(cfg)
    agent.reset([1])
    assert agent._planner_state.valid.tolist() == [True, False]
    agent.act(obs)
    assert agent._planner_state.valid.tolist() == [True, True]


def test_oracle_icem_swings_the_pendulum_up_at_a_tenth_of_the_budget():
    """The oracle's iCEM at 40 × 30 × 3 (K 10: 3,000 evaluations per step, 1/10 of the paper's CEM) from
    hanging: ≈ −360..−380 over 200 steps (CEM 100 × 30 × 5, 15,000 evaluations: > −450 in test_oracle)."""
    from domino.planning import OracleAgent, RandomAgent
    from domino.training.rollout import make_envs, rollout

    envs = make_envs(PENDULUM, "train", 1, 200, [{"mass": 1.0, "length": 1.0}])
    cfg = CEMConfig(population=40, horizon=30, iterations=3, elites=10, kind="icem")
    agent = OracleAgent(envs, cfg, seed=0, threads=1)
    ep = rollout(envs, agent, steps=200, seeds=[0])[0]
    assert float(ep.rew.sum()) > -450.0 and ep.rew[-50:].sum() > -5.0
    assert evaluations_per_step(cfg) * cfg.horizon == 3000
    agent.reset()
    assert agent._planner_state.valid.tolist() == [False]
    rand = float(rollout(envs, RandomAgent(act_dim=1, num_envs=1, seed=0), steps=200, seeds=[0])[0].rew.sum())
    assert rand < -1000.0


# -- the budget benchmark -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    from domino.training.loop import train

    out = tmp_path_factory.mktemp("runs") / "smoke"
    cfg = C.build_config(PENDULUM, "vanilla", "smoke", overrides={"iterations": 1})
    train(cfg, out, progress=False, log=lambda m: None)
    return out


def test_budget_bench_small(tmp_path, smoke_run):
    from domino.bench.budget import PAPER, format_table, run, settings_of

    assert len(settings_of(PENDULUM, "corners+train")) == 6 and len(settings_of(PENDULUM, "diagonal")) == 2
    planners = [{"kind": "cem", "population": 8, "horizon": 5, "iterations": 2, "elites": 2},
                {"kind": "icem", "population": 8, "horizon": 5, "iterations": 2, "elites": 2}]
    res = run(envs={PENDULUM: (6, "diagonal")}, planners=planners, run_dir=smoke_run, random_episodes=2, threads=1,
              out=tmp_path, log=None)
    e = res["envs"][PENDULUM]
    assert len(e["settings"]) == 2 and set(e["random_by_setting"]) == set(e["settings"])
    agents = [(r["agent"], r["kind"]) for r in e["rows"]]
    assert agents == [("oracle", "cem"), ("oracle", "icem"), ("model:vanilla", "cem"), ("model:vanilla", "icem")]
    cem, icem, m_cem, _ = e["rows"]
    assert cem["evaluations_per_step"] == 8 * 2 * 5 and icem["evaluations_per_step"] == (8 + 6 + 1) * 5
    assert m_cem["rollouts_per_candidate"] == 2 and m_cem["evaluations_per_step"] == 8 * 2 * 5 * 2  # × particles
    assert e["reference_label"] == cem["label"] and cem["normalised"] == pytest.approx(1.0)  # no paper row here
    assert all(math.isfinite(r["normalised"]) for r in e["rows"])
    for name in ("budget.json", "budget.md", "budget.png"):
        assert (tmp_path / name).stat().st_size > 100
    table = format_table(res)
    assert "icem 8×5×2 K2 β2" in table and "model:vanilla" in table
    assert PAPER == {"kind": "cem", "population": 200, "horizon": 30, "iterations": 5, "elites": 50}


def test_budget_bench_over_the_seeds_of_a_method(tmp_path, smoke_run):
    """Two run directories of one method: one row per run (labelled by seed) and their mean ± std per planner."""
    import shutil

    from domino.bench.budget import format_table, run
    from domino.training.loop import train

    other = tmp_path / "smoke-s1"
    train(C.build_config(PENDULUM, "vanilla", "smoke", seed=1, overrides={"iterations": 1}), other, progress=False,
          log=lambda m: None)
    planners = [{"kind": "cem", "population": 8, "horizon": 5, "iterations": 2, "elites": 2},
                {"kind": "icem", "population": 8, "horizon": 5, "iterations": 2, "elites": 2}]
    res = run(envs={PENDULUM: (6, "diagonal")}, planners=planners, run_dir=[smoke_run, other], random_episodes=1,
              threads=1, out=tmp_path / "out", log=None)
    e = res["envs"][PENDULUM]
    assert [r["agent"] for r in e["rows"]] == ["oracle", "oracle"] + ["model:vanilla s0"] * 2 + ["model:vanilla s1"] * 2
    assert res["run_dir"] == [str(smoke_run), str(other)]
    by_label = {m["label"]: m for m in e["model_summary"]}
    assert len(by_label) == 2
    for lab, m in by_label.items():
        v = [r["normalised"] for r in e["rows"] if r.get("method") == "vanilla" and r["label"] == lab]
        assert m["runs"] == 2 and m["seeds"] == [0, 1]
        assert m["normalised_mean"] == pytest.approx(np.mean(v)) and m["normalised_std"] == pytest.approx(np.std(v, ddof=1))
    assert "model:vanilla, mean over 2 runs (seeds 0,1)" in format_table(res)
    assert (tmp_path / "out" / "budget.png").stat().st_size > 1000
    shutil.rmtree(other)


def test_bench_cli_lists_budget():
    from typer.testing import CliRunner

    from domino.cli import app

    res = CliRunner().invoke(app, ["bench", "--only", "nope"])
    assert res.exit_code != 0 and "budget" in res.output


def test_planning_bench_times_the_fast_planners():
    from domino.bench.planning import format_table, run

    over = dict(hidden_size=8, num_layers=2, weight_decay=(0.0, 0.0, 0.0), ensemble_size=2)
    fast = [{"kind": "cem", "population": 6, "horizon": 3, "iterations": 2, "elites": 2},
            {"kind": "icem", "population": 8, "horizon": 3, "iterations": 2, "elites": 2}]
    res = run(population=6, horizon=3, iterations=1, particles=2, num_envs=(2,), precisions=("fp32",),
              compile_modes=(False,), model_overrides=over, threads=1, repeats=1, fast_planners=fast)
    rows = res["fast_rows"]
    assert [(r["kind"], r["num_envs"]) for r in rows] == [("cem", 2), ("icem", 2)]
    assert rows[0]["evaluations_per_step"] == 6 * 2 * 3 * 2 and rows[1]["evaluations_per_step"] == (8 + 6 + 1) * 3 * 2
    assert all(r["ms_per_env_step"] > 0 and r["ratio_to_floor"] == r["ms_per_plan"] / r["floor_ms"] for r in rows)
    assert "icem 8×3×2 K2" in format_table(res) and "x its floor" in format_table(res)


def test_sequences_per_iteration_sum_to_the_evaluations_per_step():
    from domino.planning import CEMConfig
    from domino.planning.search import evaluations_per_step, sequences_per_iteration

    icem = CEMConfig(kind="icem", population=64, horizon=15, iterations=3, elites=8, noise_beta=0.25)
    # N_i = floor(64 / 1.25^i) = 64, 51, 40 (floor 2K = 16); the first iteration also re-scores floor(0.3 * 8) = 2 kept
    assert sequences_per_iteration(icem) == [66, 51, 40] and evaluations_per_step(icem) == 157
    cem = CEMConfig(population=64, horizon=15, iterations=3, elites=8)
    assert sequences_per_iteration(cem) == [64, 64, 64] and evaluations_per_step(cem) == 192
    # the first control step of an episode has no shifted elites to re-score
    assert sequences_per_iteration(icem, steady=False) == [64, 51, 40] and evaluations_per_step(icem, steady=False) == 155
