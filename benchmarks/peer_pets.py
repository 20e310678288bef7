"""The peer row: mbrl-lib's PETS (PyPI ``mbrl`` 0.2.0) on our envs, through mbrl-lib's own classes.

Run mode (default): collect ``--episodes-per-iteration`` episodes of ``--episode-length`` steps per
iteration on the TRAIN split (a fresh confounder draw at every reset, the reset seeds of
``domino.training.loop.train``), train mbrl-lib's ``OneDTransitionRewardModel(GaussianMLP)`` with its
``ModelTrainer`` as ``mbrl.algorithms.pets`` does (``mbrl.util.common.train_model_and_save_model_and_data``:
normaliser refit on all data, bootstrapped batches, its epochs / patience / validation ratio), then
evaluate with OUR protocol (every test corner once + 4 train-split settings drawn as our loop draws them,
200 steps each, the same reset seeds, so rows pair with ours by seed). Planning is mbrl-lib's
``TrajectoryOptimizerAgent`` + ``CEMOptimizer`` on ``ModelEnv`` (one env at a time, as mbrl-lib plans),
with our env's batched reward function as its ``reward_fn`` and our termination function (none for
HalfCheetah / Hopper). Iteration 0 acts uniformly at random, as ours (``collect.random_first_iteration``)
and as mbrl-lib's PETS (``initial_exploration_steps`` random steps); it uses our ``RandomAgent`` with our
loop's seeds, so iteration 0's data is the data our loop collects for the same seed.

Writes RUN_DIR/config.yaml (``kind: peer``) and RUN_DIR/metrics.jsonl (one line per iteration, the keys our loop
writes that reports read, plus mbrl's ``train_epochs`` / ``grad_steps``). ``--eval-every N`` evaluates only every
N-th iteration and the last, as our ``eval.every``; the evaluation plans on a model env with a generator of its own
(seeded per evaluation), so N changes nothing that is collected or trained. Resumable: after every iteration
RUN_DIR/peer-state.pt (written atomically before the metrics line) holds what the next iteration needs: the model's
weights and elites, the Adam state, the collected episodes and the buffer's and planner's RNG states (every
iteration reseeds the global RNGs, as our loop does), so rerunning the same command continues after the last
completed iteration with the records an uninterrupted run writes (bar timings). Another config in RUN_DIR is
refused.

``--speed``: in one process, one torch thread, the time per env step of mbrl-lib's planner
(``TrajectoryOptimizerAgent`` + ``CEMOptimizer``, GaussianMLP E x 4 x 200) and of ours
(``domino.planning.MPCAgent`` as ``domino.training.build.make_agent`` builds it, vanilla E x 4 x 200, at
B = 1 and B = 10 envs) at the same planner budget, and that budget's matmul floor (its MLP forwards as a bare
batched matmul chain, ``domino.bench.planning.matmul_floor_ms``: no planner may go below it, so a speed-up over
mbrl-lib is bounded by mbrl-lib's time over the floor), plus ours at the ``paper-model`` preset's iCEM; fresh
untrained models; after a warm-up the rows take turns for ``--repeats`` rounds (median per row; process CPU
time beside wall time: the machine may be shared). Prints a table, writes JSON.

Install: not as an extra of this package. ``mbrl`` 0.2.0 (the latest; 0.1.x needs ``gym`` 0.17.2) requires
gymnasium==0.26.3 against our pinned 1.4.0 (pip: ResolutionImpossible), and its hydra-core==1.0.3 (omegaconf
2.0.6) installs but cannot be imported on Python 3.11 (``ValueError: mutable default ... for field
override_dirname``; 1.0.7, 1.1.2 and 1.2.0 fail alike): hydra-core 1.3.0 is the nearest that imports. So it
lives in its own venv, beside our pins (README "Peer row (mbrl-lib PETS)")::

    python3 -m venv /work/peer-venv
    /work/peer-venv/bin/pip install -c constraints.txt torch==2.13.0
    /work/peer-venv/bin/pip install -c constraints.txt -e .
    /work/peer-venv/bin/pip install --no-deps mbrl==0.2.0
    /work/peer-venv/bin/pip install -c constraints.txt hydra-core==1.3.0 termcolor tqdm  # omegaconf 2.3.1, antlr4 4.9.3

With that, mbrl.models, mbrl.planning, mbrl.util (common, replay_buffer, logger, math, env, mujoco), mbrl.env,
mbrl.algorithms and mbrl.types import against gymnasium 1.4; mbrl.util.dmcontrol, mbrl.third_party.dmc2gym and
mbrl.diagnostics.planet_visualizer need the old ``gym``, mbrl.util.pybullet ``pybulletgym``,
mbrl.diagnostics.control_env ``skvideo`` and mbrl.diagnostics.training_browser ``pandas`` (none used here).
hydra >= 1.1 instantiates nested ``_target_`` configs recursively (1.0 did not), so the agent config passes
``_recursive_: false`` and the GaussianMLP is built directly (``create_one_dim_tr_model`` would hand it an
instantiated activation module).

Examples::

    OMP_NUM_THREADS=1 /work/peer-venv/bin/python benchmarks/peer_pets.py --env halfcheetah-m-d --seed 0 \\
        --steps 10000 --population 100 --horizon 15 --particles 5 --eval-every 5 \\
        --out runs/peer/halfcheetah-m-d/pets-mbrl-s0   # the committed results/peer run's budget
    OMP_NUM_THREADS=1 /work/peer-venv/bin/python benchmarks/peer_pets.py --speed --out speed.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

# -- mbrl-lib's pets_halfcheetah defaults ----------------------------------------------------------
# Read from the files packaged in the mbrl 0.2.0 wheel (mbrl/examples/conf/...); the wheel lacks
# conf/action_optimizer/cem.yaml, read from facebookresearch/mbrl-lib's mbrl/examples/conf/action_optimizer/cem.yaml.
MBRL_PETS_HALFCHEETAH: dict[str, Any] = {
    # overrides/pets_halfcheetah.yaml
    "population": 400,  # cem_population_size
    "horizon": 30,  # planning_horizon
    "iterations": 5,  # cem_num_iters
    "elite_ratio": 0.16,  # cem_elite_ratio (CEMOptimizer: elites = ceil(population * elite_ratio) = 64)
    "alpha": 0.12,  # cem_alpha
    "clipped_normal": False,  # cem_clipped_normal
    "num_elites": 5,  # num_elites (elite ensemble members)
    "lr": 0.00028,  # model_lr
    "weight_decay": 0.0001,  # model_wd
    "batch_size": 32,  # model_batch_size
    "validation_ratio": 0.0,  # validation_ratio
    "epochs": 12,  # num_epochs_train_model
    "patience": 12,  # patience
    # algorithm/pets.yaml
    "particles": 20,  # num_particles
    "replan_freq": 1,  # agent.replan_freq
    "normalize": True, "normalize_double_precision": True, "target_is_delta": True,
    # dynamics_model/gaussian_mlp_ensemble.yaml
    "ensemble_size": 7, "num_layers": 4, "hid_size": 200, "propagation_method": "random_model",
    "activation": "torch.nn.SiLU", "learn_logvar_bounds": False,
    # action_optimizer/cem.yaml (repository; not in the wheel)
    "return_mean_elites": True,
    # ModelTrainer.train's default (mbrl/models/model_trainer.py), passed on by train_model_and_save_model_and_data
    "improvement_threshold": 0.01,
}
# obs_process_fn of overrides/pets_halfcheetah.yaml (our HalfCheetah-m-d obs = PETS's: [v_x, qpos[1:], qvel])
MBRL_HALFCHEETAH_PREPROCESS = "mbrl.env.pets_halfcheetah.HalfCheetahEnv.preprocess_fn"

EVAL_SETTINGS, EVAL_TRAIN_EPISODES, EVAL_EPISODE_LENGTH = "corners", 4, 200  # our presets learn / paper-model
SPEED_NUM_ENVS = (1, 10)  # ours at B = 1 and at the loop's collect.num_envs = 10
# the paper-model preset's planner (src/domino/presets/paper-model.yaml), timed for reference
PAPER_MODEL_PLANNER = {"kind": "icem", "population": 64, "horizon": 15, "iterations": 3, "elites": 8,
                       "noise_beta": 0.25, "particles": 5}


class PeerError(RuntimeError):
    """A bad argument or run directory (printed as one error line)."""


# ---------------------------------------------------------------------------------------------------
# our side: seeds, settings, keys and the run-directory format (no mbrl needed)
# ---------------------------------------------------------------------------------------------------
def loop_seed(*parts: int) -> int:
    """= ``domino.training.loop._seed`` (private there): a 31-bit seed derived from (run seed, iteration, ...)."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0] & 0x7FFFFFFF)


def random_train_settings(env_id: str, count: int, seed: int) -> list[dict]:
    """= ``domino.training.evaluation.random_train_settings``: ``count`` train-split confounder draws."""
    from domino.envs.confounders import draw
    from domino.envs.registry import env_class

    sets = env_class(env_id).space.resolve("train")
    rng = np.random.default_rng(seed)
    return [draw(sets, rng) for _ in range(count)]


def eval_plan(env_id: str, seed: int, iteration: int) -> dict[str, list]:
    """The evaluation episodes after ``iteration`` as ``domino.training.evaluation.evaluate_protocol`` runs them:
    per split, (setting, reset seed) pairs; the test split's corners once each, 4 train-split draws."""
    from domino.training.rollout import evaluation_settings

    test = evaluation_settings(env_id, "test", EVAL_SETTINGS)
    train = random_train_settings(env_id, EVAL_TRAIN_EPISODES, loop_seed(seed, 4))
    test_seed, train_seed = loop_seed(seed, iteration, 3), loop_seed(seed, iteration, 5)
    return {
        "test": [(s, loop_seed(test_seed, i)) for i, s in enumerate(test)],  # evaluate_agent: _seed(seed, i)
        "train": [(s, loop_seed(train_seed, i)) for i, s in enumerate(train)],
    }


def collect_seeds(seed: int, iteration: int, episodes: int, num_envs: int = 10) -> list[tuple[int, int]]:
    """(reset seed, agent seed) of each collected episode, as ``domino.training.loop.train`` collects in
    batches of ``collect.num_envs`` = 10: reset ``_seed(seed, it, 2, i)``, agent ``_seed(seed, it, 1, first)``."""
    n = min(num_envs, episodes)
    return [(loop_seed(seed, iteration, 2, i), loop_seed(seed, iteration, 1, (i // n) * n)) for i in range(episodes)]


def mean_by_key(keys: Sequence[str], returns: Sequence[float]) -> dict[str, float]:
    """Mean return per setting key (the episode's ``env_key``, e.g. ``mass=0.5,damping=1.5``)."""
    by: dict[str, list[float]] = {}
    for k, r in zip(keys, returns):
        by.setdefault(k, []).append(float(r))
    return {k: float(np.mean(v)) for k, v in by.items()}


def iterations_for(steps: int, episodes: int, episode_length: int) -> int:
    """Whole iterations of ``episodes`` x ``episode_length`` steps in ``steps`` total env steps (>= 1)."""
    per = episodes * episode_length
    if steps < per:
        raise PeerError(f"--steps {steps} is less than one iteration ({episodes} episodes x {episode_length} steps = {per})")
    return steps // per


def elites_of(population: int, elite_ratio: float) -> int:
    """mbrl's CEMOptimizer: ``ceil(population * elite_ratio)`` elites (400 x 0.16 -> 64)."""
    return int(np.ceil(population * elite_ratio))


def peer_config(args: argparse.Namespace, version: str) -> dict[str, Any]:
    """config.yaml of a peer run (``kind: peer``)."""
    from domino.envs import env_info

    return {
        "kind": "peer",
        "library": "mbrl",
        "version": version,
        "env": env_info(args.env).id,
        "method": "pets-mbrl",
        "seed": int(args.seed),
        "iterations": iterations_for(args.steps, args.episodes_per_iteration, args.episode_length),
        "torch_threads": 1,
        "collect": {"episodes": int(args.episodes_per_iteration), "episode_length": int(args.episode_length),
                    "random_first_iteration": True},
        "planner": {"optimizer": "mbrl.planning.CEMOptimizer", "population": int(args.population),
                    "horizon": int(args.horizon), "iterations": int(args.cem_iterations),
                    "elite_ratio": float(args.elite_ratio), "elites": elites_of(args.population, args.elite_ratio),
                    "alpha": float(args.alpha), "particles": int(args.particles),
                    "clipped_normal": MBRL_PETS_HALFCHEETAH["clipped_normal"],
                    "return_mean_elites": MBRL_PETS_HALFCHEETAH["return_mean_elites"],
                    "replan_freq": MBRL_PETS_HALFCHEETAH["replan_freq"]},
        "model": {"class": "mbrl.models.GaussianMLP", "ensemble_size": int(args.ensemble_size),
                  "num_elites": int(args.num_elites), "num_layers": int(args.num_layers),
                  "hid_size": int(args.hid_size), "activation": MBRL_PETS_HALFCHEETAH["activation"],
                  "propagation_method": MBRL_PETS_HALFCHEETAH["propagation_method"],
                  "obs_process_fn": obs_process_name(args.env), "no_delta_list": no_delta_list(args.env),
                  "lr": float(args.lr), "weight_decay": float(args.weight_decay), "batch_size": int(args.batch_size),
                  "epochs": int(args.epochs), "patience": int(args.patience),
                  "validation_ratio": float(args.validation_ratio)},
        "eval": {"settings": EVAL_SETTINGS, "train_episodes": EVAL_TRAIN_EPISODES,
                 "episode_length": EVAL_EPISODE_LENGTH,
                 **({"every": int(args.eval_every)} if args.eval_every != 1 else {})},  # as our config.yaml
    }


def check_run_dir(run_dir: Path, cfg: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
    """The state file a run in ``run_dir`` resumes from (after its iteration ``state["iteration"]``; None: a fresh or
    empty directory). PeerError for a file, another config (``cfg``: this command's), or metrics that the state file
    does not cover."""
    import yaml

    from domino.runs import PEER_STATE, read_metrics

    if run_dir.is_file():
        raise PeerError(f"{str(run_dir)!r} is a file, not a run directory")
    saved = yaml.safe_load((run_dir / "config.yaml").read_text()) if (run_dir / "config.yaml").exists() else None
    if saved is not None and cfg is not None and saved != dict(cfg):
        diff = sorted(k for k in set(saved) | set(cfg) if saved.get(k) != cfg.get(k))
        raise PeerError(f"{str(run_dir)!r} holds a peer run with another config (differs in {', '.join(diff)}); "
                        f"use another --out")
    done = len(read_metrics(run_dir))  # strict, as our runs' (a torn last line is not a record)
    state = _load_state(run_dir) if (run_dir / PEER_STATE).exists() else None
    if done and state is None:
        raise PeerError(f"{str(run_dir)!r} holds {done} metrics lines and no {PEER_STATE} (a run of an older "
                        f"version, not resumable): use another --out")
    if state is not None and not done <= state["iteration"] + 1 <= done + 1:
        raise PeerError(f"{str(run_dir / PEER_STATE)!r} is at iteration {state['iteration']} but metrics.jsonl holds "
                        f"{done} lines")
    return state


def _load_state(run_dir: Path) -> dict[str, Any]:
    import torch

    from domino.runs import PEER_STATE

    return torch.load(run_dir / PEER_STATE, map_location="cpu", weights_only=False)


def _save_state(run_dir: Path, it: int, record: dict, model, trainer, generator, buffer, episodes: list) -> None:
    """Everything iteration ``it + 1`` needs, one file written atomically (the normaliser is refit from the buffer)."""
    import io

    import torch

    from domino.runs import PEER_STATE
    from domino.utils import atomic_write_bytes

    payload = {"iteration": it, "record": record, "model": model.state_dict(), "elites": model.model.elite_models,
               "optimizer": trainer.optimizer.state_dict(), "generator": generator.get_state(),
               "buffer_rng": buffer.rng.bit_generator.state,
               "episodes": [(ep.obs, ep.act, ep.rew, ep.env_key) for ep in episodes]}
    blob = io.BytesIO()
    torch.save(payload, blob)
    atomic_write_bytes(run_dir / PEER_STATE, blob.getvalue())


def _add_to_buffer(buffer, episodes) -> None:
    for ep in episodes:
        for t in range(len(ep.act)):
            buffer.add(ep.obs[t], ep.act[t], ep.obs[t + 1], float(ep.rew[t]), False, t == len(ep.act) - 1)


# -- how mbrl's model sees our observations ---------------------------------------------------------
def obs_process_name(env_id: str) -> str | None:
    """mbrl's own obs_process_fn for HalfCheetah-m-d (its pets_halfcheetah override), else our ModelSpec's."""
    from domino.envs import env_info, get_model_spec

    if env_info(env_id).id == "domino/HalfCheetah-m-d-v0":
        return MBRL_HALFCHEETAH_PREPROCESS
    spec = get_model_spec(env_id)
    return "ModelSpec" if (spec.angle_dims or spec.dropped_input_dims) else None


def no_delta_list(env_id: str) -> list[int]:
    """Dims predicted directly, not as deltas: our ModelSpec's absolute_target_dims (HalfCheetah: [0], as
    mbrl's pets_halfcheetah ``no_delta_list``)."""
    from domino.envs import get_model_spec

    return [int(d) for d in get_model_spec(env_id).absolute_target_dims]


def spec_obs_process(env_id: str):
    """Our ModelSpec as an mbrl obs_process_fn (np or torch, [..., o]): each angle dim -> (sin, cos) in place,
    dropped dims left out; None when the spec changes nothing. For HalfCheetah this equals mbrl's
    ``HalfCheetahEnv.preprocess_fn`` ([1, sin 2, cos 2, 3:])."""
    from domino.envs import get_model_spec

    spec = get_model_spec(env_id)
    angles, dropped = set(spec.angle_dims), set(spec.dropped_input_dims)
    if not angles and not dropped:
        return None

    def process(obs):
        import torch

        lib = torch if isinstance(obs, torch.Tensor) else np
        parts = []
        for d in range(obs.shape[-1]):
            if d in dropped:
                continue
            col = obs[..., d:d + 1]
            parts += [lib.sin(col), lib.cos(col)] if d in angles else [col]
        return torch.cat(parts, dim=-1) if lib is torch else np.concatenate(parts, axis=-1)

    return process


# ---------------------------------------------------------------------------------------------------
# mbrl side (imported lazily: the helpers above run without mbrl)
# ---------------------------------------------------------------------------------------------------
def mbrl_version() -> str:
    import mbrl

    return str(getattr(mbrl, "__version__", "unknown"))


def _obs_process_fn(env_id: str):
    name = obs_process_name(env_id)
    if name == MBRL_HALFCHEETAH_PREPROCESS:
        from mbrl.env.pets_halfcheetah import HalfCheetahEnv

        return HalfCheetahEnv.preprocess_fn
    return spec_obs_process(env_id)


def build_mbrl_model(env_id: str, obs_dim: int, act_dim: int, ensemble_size: int, num_elites: int,
                     num_layers: int, hid_size: int, device: str = "cpu"):
    """``OneDTransitionRewardModel(GaussianMLP)`` as ``mbrl.util.common.create_one_dim_tr_model`` builds it from
    pets.yaml + gaussian_mlp_ensemble.yaml + the pets_halfcheetah override (obs rewards not learned)."""
    import mbrl.models

    process = _obs_process_fn(env_id)
    in_obs = obs_dim if process is None else int(process(np.zeros((1, obs_dim))).shape[-1])
    net = mbrl.models.GaussianMLP(
        in_size=in_obs + act_dim, out_size=obs_dim, device=device, num_layers=num_layers,
        ensemble_size=ensemble_size, hid_size=hid_size, deterministic=False,
        propagation_method=MBRL_PETS_HALFCHEETAH["propagation_method"],
        learn_logvar_bounds=MBRL_PETS_HALFCHEETAH["learn_logvar_bounds"],
        activation_fn_cfg={"_target_": MBRL_PETS_HALFCHEETAH["activation"]},
    )
    return mbrl.models.OneDTransitionRewardModel(
        net, target_is_delta=MBRL_PETS_HALFCHEETAH["target_is_delta"], normalize=MBRL_PETS_HALFCHEETAH["normalize"],
        normalize_double_precision=MBRL_PETS_HALFCHEETAH["normalize_double_precision"], learned_rewards=False,
        obs_process_fn=process, no_delta_list=no_delta_list(env_id) or None, num_elites=num_elites,
    )


def build_model_env(env, model, env_id: str, generator):
    """mbrl's ModelEnv with our batched reward (obs, act, next_obs) and termination as its reward_fn /
    termination_fn (mbrl calls them as f(act, next_obs) -> [N, 1]; the current obs comes from the model state)."""
    import torch
    from mbrl.models import ModelEnv

    from domino.envs import get_reward_fn, get_termination_fn

    reward, done = get_reward_fn(env_id), get_termination_fn(env_id)

    class _ModelEnv(ModelEnv):  # remembers model_state["obs"] so that rewards may read obs as ours do
        def step(self, actions, model_state, sample=False):
            self.obs_before = model_state["obs"]
            return super().step(actions, model_state, sample)

    holder: list = []

    def reward_fn(act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        return reward(holder[0].obs_before, act, next_obs).reshape(-1, 1)

    def termination_fn(act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        if done is None:
            return torch.zeros(next_obs.shape[0], 1, dtype=torch.bool, device=next_obs.device)
        return done(holder[0].obs_before, act, next_obs).reshape(-1, 1).bool()

    model_env = _ModelEnv(env, model, termination_fn, reward_fn, generator=generator)
    holder.append(model_env)
    return model_env


def build_mbrl_agent(model_env, act_low, act_high, population: int, horizon: int, iterations: int,
                     elite_ratio: float, alpha: float, particles: int, device: str = "cpu"):
    """TrajectoryOptimizerAgent + CEMOptimizer by ``mbrl.planning.create_trajectory_optim_agent_for_model`` from
    algorithm/pets.yaml's agent and action_optimizer/cem.yaml (values as above)."""
    import omegaconf
    import mbrl.planning

    agent_cfg = omegaconf.OmegaConf.create({
        "_target_": "mbrl.planning.TrajectoryOptimizerAgent",
        # hydra >= 1.1 instantiates nested _target_ configs first (hydra 1.0, mbrl's pin, did not): keep
        # optimizer_cfg a config, which TrajectoryOptimizer completes with the bounds and instantiates itself
        "_recursive_": False,
        "action_lb": [float(v) for v in act_low], "action_ub": [float(v) for v in act_high],
        "planning_horizon": int(horizon), "replan_freq": MBRL_PETS_HALFCHEETAH["replan_freq"], "verbose": False,
        "optimizer_cfg": {
            "_target_": "mbrl.planning.CEMOptimizer", "num_iterations": int(iterations),
            "elite_ratio": float(elite_ratio), "population_size": int(population), "alpha": float(alpha),
            "lower_bound": "???", "upper_bound": "???",
            "return_mean_elites": MBRL_PETS_HALFCHEETAH["return_mean_elites"], "device": device,
            "clipped_normal": MBRL_PETS_HALFCHEETAH["clipped_normal"],
        },
    })
    return mbrl.planning.create_trajectory_optim_agent_for_model(model_env, agent_cfg, num_particles=int(particles))


class MbrlAgents:
    """Our rollout's Agent protocol over one mbrl TrajectoryOptimizerAgent per env (planned one env at a time)."""

    def __init__(self, agents: Sequence[Any]) -> None:
        self.agents = list(agents)

    def reset(self, indices=None) -> None:
        for a in self.agents:
            a.reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.stack([np.asarray(a.act(o), dtype=np.float32) for a, o in zip(self.agents, obs)])

    def observe(self, obs, act, next_obs) -> None:
        pass


def _train_model(model, trainer, buffer, args) -> dict[str, Any]:
    """One model update as mbrl.algorithms.pets does (``mbrl.util.common.train_model_and_save_model_and_data``
    without the saving: the same iterators, normaliser refit and ``ModelTrainer.train`` arguments), counting
    its epochs and gradient steps."""
    import mbrl.util.common

    dataset_train, dataset_val = mbrl.util.common.get_basic_buffer_iterators(
        buffer, args.batch_size, args.validation_ratio, ensemble_size=len(model), shuffle_each_epoch=True,
        bootstrap_permutes=False)
    model.update_normalizer(buffer.get_all())
    steps = [0]

    def on_batch(epoch, loss, meta, mode):
        if mode == "train":
            steps[0] += 1

    losses, scores = trainer.train(dataset_train, dataset_val=dataset_val, num_epochs=args.epochs or None,
                                   patience=args.patience, improvement_threshold=MBRL_PETS_HALFCHEETAH["improvement_threshold"],
                                   batch_callback=on_batch, silent=True)
    return {"train_epochs": len(losses), "grad_steps": steps[0],
            "model_train_loss": float(losses[-1]) if losses else None,
            "model_val_score": float(scores[-1]) if scores else None,
            "model_best_val_score": float(min(scores)) if scores else None,
            "train_size": int(dataset_train.num_stored),
            "val_size": int(dataset_val.num_stored) if dataset_val is not None else 0}


def run(args: argparse.Namespace, log=print) -> list[dict]:
    """The peer run: writes RUN_DIR/config.yaml and one metrics line per iteration; returns the records. Holds the
    run directory's lock as our commands do (one writer per run directory; `domino status` shows its pid)."""
    from domino.runs import writing

    with writing(args.out):
        return _run(args, log)


def _run(args: argparse.Namespace, log) -> list[dict]:
    import torch
    import yaml

    import mbrl.models
    import mbrl.util

    import domino.envs  # noqa: F401  (registers domino/*-v0)
    from domino.envs import env_info
    from domino.planning import RandomAgent
    from domino.training.rollout import RolloutStats, make_envs, rollout
    from domino.utils import append_jsonl, atomic_write_text, seed_everything

    from domino import config as C
    from domino.data import Episode
    from domino.runs import repair_metrics, scan_metrics

    run_dir = Path(args.out)
    torch.set_num_threads(1)
    env_id = env_info(args.env).id
    cfg = peer_config(args, mbrl_version())
    state = check_run_dir(run_dir, cfg)  # loaded once: the resume's whole state
    start = 0 if state is None else int(state["iteration"]) + 1
    if not (run_dir / "config.yaml").exists():
        atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))

    seed_everything(args.seed)
    probe = make_envs(env_id, "train", 1, args.episode_length)[0]
    obs_dim, act_dim = probe.observation_space.shape[0], probe.action_space.shape[0]
    low, high = probe.action_space.low, probe.action_space.high
    model = build_mbrl_model(env_id, obs_dim, act_dim, args.ensemble_size, args.num_elites, args.num_layers,
                             args.hid_size)
    # the evaluation's model env samples from a generator of its own, seeded per evaluation as our loop seeds its
    # evaluation agents: how often the run evaluates (--eval-every) leaves what it collects and trains unchanged
    eval_generator = torch.Generator(device="cpu")
    eval_model_env = build_model_env(probe, model, env_id, eval_generator)
    generator = torch.Generator(device="cpu").manual_seed(int(args.seed))  # as mbrl.algorithms.pets
    model_env = build_model_env(probe, model, env_id, generator)
    trainer = mbrl.models.ModelTrainer(model, optim_lr=args.lr, weight_decay=args.weight_decay)
    dtype = np.double  # pets: normalize_double_precision -> a float64 buffer
    buffer = mbrl.util.ReplayBuffer(args.steps, (obs_dim,), (act_dim,), obs_type=dtype, action_type=dtype,
                                    reward_type=dtype, rng=np.random.default_rng(args.seed))

    def agents(count: int, planning_env=model_env):
        return MbrlAgents([build_mbrl_agent(planning_env, low, high, args.population, args.horizon, args.cem_iterations,
                                            args.elite_ratio, args.alpha, args.particles) for _ in range(count)])

    collect_env = make_envs(env_id, "train", 1, args.episode_length)
    n_envs = min(10, args.episodes_per_iteration)
    random_envs = make_envs(env_id, "train", n_envs, args.episode_length)
    records = repair_metrics(scan_metrics(run_dir), state)  # a torn last line dropped, a line a kill missed appended
    all_eps, wall_before = [], 0.0
    if state is not None:  # resume after iteration start - 1
        all_eps = [Episode(obs=o, act=a, rew=r, env_key=k) for o, a, r, k in state["episodes"]]
        _add_to_buffer(buffer, all_eps)
        buffer.rng.bit_generator.state = state["buffer_rng"]
        model.load_state_dict(state["model"])
        model.update_normalizer(buffer.get_all())  # what the last _train_model fit, from the same data
        if state["elites"] is not None:  # None: every member plans (num_elites = ensemble size)
            model.set_elite(state["elites"])
        trainer.optimizer.load_state_dict(state["optimizer"])
        generator.set_state(state["generator"])
        wall_before = float(records[-1]["wall_s"])
        log(f"resuming after iteration {start - 1} of {cfg['iterations']} ({records[-1]['env_steps']} env steps)")
    env_steps = sum(len(ep.act) for ep in all_eps)
    eval_schedule = C.EvalConfig(episode_length=EVAL_EPISODE_LENGTH, train_episodes=EVAL_TRAIN_EPISODES,
                                 settings=EVAL_SETTINGS, every=int(args.eval_every))  # our protocol, our schedule
    t_run = time.perf_counter() - wall_before
    for it in range(start, cfg["iterations"]):
        seed_everything(loop_seed(args.seed, it, 0))
        t0 = time.perf_counter()
        stats = RolloutStats()
        new_eps = []
        plan = collect_seeds(args.seed, it, args.episodes_per_iteration, n_envs)
        if it == 0:  # random actions, our RandomAgent in our loop's batches and seeds (identical data to ours)
            for first in range(0, len(plan), n_envs):
                chunk = plan[first:first + n_envs]
                new_eps += rollout(random_envs[:len(chunk)], RandomAgent(act_dim, len(chunk), seed=chunk[0][1]),
                                   args.episode_length, [s for s, _ in chunk], stats)
        else:  # mbrl's agent, one env at a time
            for reset_seed, _ in plan:
                new_eps += rollout(collect_env, agents(1), args.episode_length, [reset_seed], stats)
        _add_to_buffer(buffer, new_eps)
        all_eps += new_eps
        collect_s = time.perf_counter() - t0
        env_steps += stats.steps
        t0 = time.perf_counter()
        train_info = _train_model(model, trainer, buffer, args)
        train_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        result, eval_stats = {}, RolloutStats()
        evaluates = eval_schedule.evaluates(it, cfg["iterations"])
        eval_generator.manual_seed(loop_seed(args.seed, it, 3))
        for split, pairs in (eval_plan(env_id, args.seed, it) if evaluates else {}).items():
            keys, returns = [], []
            for setting, reset_seed in pairs:
                env = make_envs(env_id, split, 1, EVAL_EPISODE_LENGTH, [setting])
                ep = rollout(env, agents(1, eval_model_env), EVAL_EPISODE_LENGTH, [reset_seed], eval_stats)[0]
                keys.append(ep.env_key)
                returns.append(float(ep.rew.sum()))
                env[0].close()
            result[split] = (float(np.mean(returns)), mean_by_key(keys, returns))
        eval_s = time.perf_counter() - t0
        evaluation = {
            "train_return": result["train"][0],
            "train_return_by_setting": result["train"][1],
            "test_return": result["test"][0],
            "test_return_by_setting": result["test"][1],
            "pred_error_test": None,  # our Trainer's metric; not computed for mbrl's model
            "eval_plan_ms_per_step": round(eval_stats.plan_ms_per_step, 3),
        } if evaluates else {}
        record = {
            "iteration": it,
            "env_steps": env_steps,
            "episodes": len(all_eps),
            "wall_s": round(time.perf_counter() - t_run, 3),
            "collect_return": float(np.mean([ep.rew.sum() for ep in new_eps])),
            **evaluation,
            "collect_s": round(collect_s, 3),
            "train_s": round(train_s, 3),
            "eval_s": round(eval_s, 3),
            "plan_ms_per_step": None if it == 0 else round(stats.plan_ms_per_step, 3),  # B = 1: per env step
            "plan_s": round(stats.act_seconds, 3),
            **train_info,
        }
        _save_state(run_dir, it, record, model, trainer, generator, buffer, all_eps)
        append_jsonl(run_dir / "metrics.jsonl", record)
        records.append(record)
        scores = (f"train {record['train_return']:.1f} test {record['test_return']:.1f}, eval plan "
                  f"{record['eval_plan_ms_per_step']:.0f} ms/step" if evaluates else "not evaluated")
        log(f"iteration {it}: env_steps {env_steps} collect {record['collect_return']:.1f} {scores} "
            f"({train_info['train_epochs']} epochs, {train_info['grad_steps']} grad steps; "
            f"{collect_s:.0f}s collect, {train_s:.0f}s train, {eval_s:.0f}s eval)")
    return records


# ---------------------------------------------------------------------------------------------------
# --speed
# ---------------------------------------------------------------------------------------------------
def _timed(fn) -> tuple[float, float]:
    """(wall ms, process CPU ms) of one call."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return 1e3 * (time.perf_counter() - w0), 1e3 * (time.process_time() - c0)


def _fake_transitions(obs_dim: int, act_dim: int, seed: int, n: int = 4096):
    """O(1) states and steps (as HalfCheetah's) to fit both models' normalisers, as domino.bench.planning does."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, obs_dim))
    act = rng.uniform(-1, 1, size=(n, act_dim))
    return obs, act, obs + rng.normal(size=obs.shape)


def speed(args: argparse.Namespace, log=print) -> dict[str, Any]:
    """Time per env step of mbrl's planner vs ours at the same planner budget; one torch thread, one process.

    Every row is warmed up once, then the rows take turns (``--repeats`` rounds, one planning call each per
    round), so that load from other jobs on a shared machine falls on all rows alike; the median per row is
    reported, with the process CPU time beside the wall time (1 thread: CPU time ~ wall time when unloaded).
    """
    import torch

    import domino.envs  # noqa: F401
    from domino import config as C
    from domino.bench.planning import matmul_floor_ms
    from domino.envs import env_info
    from domino.training.build import make_agent, make_trainer

    torch.set_num_threads(1)
    env_id = env_info(args.env).id
    elites = elites_of(args.population, args.elite_ratio)
    budget = {"population": args.population, "horizon": args.horizon, "iterations": args.cem_iterations,
              "elites": elites, "alpha": args.alpha, "particles": args.particles}
    model_size = {"ensemble_size": args.speed_ensemble_size, "num_layers": args.num_layers, "hid_size": args.hid_size}
    probe = make_probe(env_id)
    obs_dim, act_dim = probe.observation_space.shape[0], probe.action_space.shape[0]
    obs0, _ = probe.reset(seed=args.seed)
    obs0 = obs0.astype(np.float32)
    rng = np.random.default_rng(args.seed)
    rows: list[dict[str, Any]] = []  # each with its "call" (one planning step of all its envs)

    # -- mbrl: TrajectoryOptimizerAgent + CEMOptimizer on GaussianMLP E x 4 x 200, one env at a time
    import mbrl.types

    model = build_mbrl_model(env_id, obs_dim, act_dim, args.speed_ensemble_size, args.speed_ensemble_size,
                             args.num_layers, args.hid_size)
    o, a, n = _fake_transitions(obs_dim, act_dim, args.seed)
    model.update_normalizer(mbrl.types.TransitionBatch(o, a, n, np.zeros(len(o)), np.zeros(len(o), bool),
                                                       np.zeros(len(o), bool)))
    model_env = build_model_env(probe, model, env_id, torch.Generator().manual_seed(args.seed))
    theirs = build_mbrl_agent(model_env, probe.action_space.low, probe.action_space.high, args.population,
                              args.horizon, args.cem_iterations, args.elite_ratio, args.alpha, args.particles)
    theirs.reset()
    rows.append({"planner": "mbrl-cem", "impl": "mbrl-lib", "num_envs": 1, "budget": dict(budget),
                 "call": lambda: theirs.act(obs0)})

    # -- ours: MPCAgent as build.make_agent builds it (vanilla E x 4 x 200, as preset paper-model), B = 1 and 10
    def ours(planner: dict, label: str) -> None:
        overrides = {f"planner.{k}": v for k, v in planner.items()}
        overrides.update({"model.ensemble_size": args.speed_ensemble_size, "model.num_layers": args.num_layers,
                          "model.hidden_size": args.hid_size})
        cfg = C.build_config(env_id, "vanilla", "paper-model", args.seed, overrides)
        trainer = make_trainer(cfg)
        o, a, n = (torch.as_tensor(x, dtype=torch.float32) for x in _fake_transitions(obs_dim, act_dim, args.seed))
        trainer.world_model.fit_normalizers(o, a, n, n - o)
        trainer.world_model.eval()
        if label == "mbrl-cem":  # the floor of this budget: its MLP forwards as a bare matmul chain, one env
            per_member = planner["population"] * planner["particles"] // args.speed_ensemble_size
            calls = planner["horizon"] * planner["iterations"]
            rows.append({"planner": label, "impl": "matmul floor", "num_envs": 1, "budget": dict(planner),
                         "call": lambda wm=trainer.world_model: matmul_floor_ms(wm, per_member, calls, "fp32", 1)})
        for b in SPEED_NUM_ENVS:
            agent = make_agent(cfg, trainer, b, args.seed)
            obs = (obs0[None] + 0.01 * rng.normal(size=(b, obs_dim))).astype(np.float32)
            agent.reset()
            rows.append({"planner": label, "impl": f"ours B={b}", "num_envs": b, "budget": dict(planner),
                         "call": lambda agent=agent, obs=obs: agent.act(obs)})

    ours({"kind": "cem", **budget, "execute": "mean"}, "mbrl-cem")
    ours(dict(PAPER_MODEL_PLANNER), "paper-model")
    for r in rows:
        r["call"]()  # warm-up
        r["wall_ms"], r["cpu_ms"] = [], []
    for round_ in range(args.repeats):
        for r in rows:
            wall, cpu = _timed(r["call"])
            r["wall_ms"].append(round(wall, 1))
            r["cpu_ms"].append(round(cpu, 1))
        log(f"round {round_ + 1}/{args.repeats}: " + ", ".join(
            f"{r['planner']} {r['impl']} {r['wall_ms'][-1] / r['num_envs']:.0f}" for r in rows) + " ms per env step")
    for r in rows:
        del r["call"]
        r["ms_per_env_step"] = round(statistics.median(r["wall_ms"]) / r["num_envs"], 1)
        r["cpu_ms_per_env_step"] = round(statistics.median(r["cpu_ms"]) / r["num_envs"], 1)
    ref = rows[0]
    floor = next(r for r in rows if r["impl"] == "matmul floor")
    for r in rows:
        r["speedup_vs_mbrl"] = round(ref["ms_per_env_step"] / r["ms_per_env_step"], 2)
        r["cpu_speedup_vs_mbrl"] = round(ref["cpu_ms_per_env_step"] / r["cpu_ms_per_env_step"], 2)
        if r["planner"] == floor["planner"]:  # CPU time over the floor's, the same budget
            r["cpu_x_floor"] = round(r["cpu_ms_per_env_step"] / floor["cpu_ms_per_env_step"], 2)
    return {"env": env_id, "mbrl_version": mbrl_version(), "torch": torch.__version__, "torch_threads": 1,
            "repeats": args.repeats, "seed": args.seed, "budget": budget, "model": model_size, **source_state(),
            "rows": rows}


def source_state() -> dict[str, Any]:
    """The commit our side was timed at, and whether src/ had uncommitted changes (a shared work tree)."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "src"], cwd=root, capture_output=True, text=True,
                               timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {"git_head": None, "src_dirty": None}
    return {"git_head": head.stdout.strip() or None, "src_dirty": bool(dirty.stdout.strip()) if dirty.returncode == 0 else None}


def make_probe(env_id: str):
    from domino.training.rollout import make_envs

    return make_envs(env_id, "train", 1, EVAL_EPISODE_LENGTH)[0]


def format_speed(result: Mapping[str, Any]) -> str:
    b, m = result["budget"], result["model"]
    lines = [f"{result['env']}: planner budget CEM {b['population']} x {b['horizon']} x {b['iterations']}, "
             f"{b['elites']} elites, alpha {b['alpha']}, {b['particles']} particles; model "
             f"{m['ensemble_size']} x {m['num_layers']} x {m['hid_size']}; 1 torch thread; median of {result['repeats']}",
             f"{'planner':12s} {'impl':12s} {'ms/env step':>12s} {'x vs mbrl':>10s} {'CPU ms/step':>12s} {'CPU x':>7s} "
             f"{'CPU / floor':>11s}"]
    for r in result["rows"]:
        x_floor = f"{r['cpu_x_floor']:11.2f}" if "cpu_x_floor" in r else f"{'':11s}"
        lines.append(f"{r['planner']:12s} {r['impl']:12s} {r['ms_per_env_step']:12.1f} {r['speedup_vs_mbrl']:10.2f} "
                     f"{r['cpu_ms_per_env_step']:12.1f} {r['cpu_speedup_vs_mbrl']:7.2f} {x_floor}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------
class _HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """The epilog as written, each option's default shown."""


def parser() -> argparse.ArgumentParser:
    d = MBRL_PETS_HALFCHEETAH
    p = argparse.ArgumentParser(
        prog="peer_pets.py", formatter_class=_HelpFormatter,
        description="mbrl-lib's PETS on our envs (the peer row), or --speed: its planner's time per env step vs ours.",
        epilog="Defaults are mbrl-lib's pets_halfcheetah config (overrides/pets_halfcheetah.yaml, algorithm/pets.yaml,\n"
               "dynamics_model/gaussian_mlp_ensemble.yaml, action_optimizer/cem.yaml). Needs `mbrl` in a separate venv\n"
               "(see this file's docstring). Writes RUN_DIR/config.yaml + metrics.jsonl, or with --speed a JSON file.")
    p.add_argument("--env", default="halfcheetah-m-d", help="our env id or alias (halfcheetah-m-d, hopper-m-d, ...)")
    p.add_argument("--seed", type=int, default=0, help="run seed (reset seeds and evaluation settings as our loop's)")
    p.add_argument("--steps", type=int, default=10000, help="total env steps collected (whole iterations)")
    p.add_argument("--episode-length", type=int, default=200, help="steps per collected episode")
    p.add_argument("--episodes-per-iteration", type=int, default=10,
                   help="episodes collected between model updates (then train + evaluate)")
    p.add_argument("--out", help="RUN_DIR (a rerun resumes it; another config is refused), or the --speed JSON file")
    p.add_argument("--eval-every", type=int, default=1,
                   help="evaluate only every N-th iteration and the last (our eval.every)")
    g = p.add_argument_group("planner (mbrl.planning.CEMOptimizer via TrajectoryOptimizerAgent)")
    g.add_argument("--population", type=int, default=d["population"], help="CEM population (cem_population_size)")
    g.add_argument("--horizon", type=int, default=d["horizon"], help="planning horizon (planning_horizon)")
    g.add_argument("--cem-iterations", type=int, default=d["iterations"], help="CEM iterations (cem_num_iters)")
    g.add_argument("--elite-ratio", type=float, default=d["elite_ratio"],
                   help="elites = ceil(population x ratio) (cem_elite_ratio; 400 x 0.16 = 64)")
    g.add_argument("--alpha", type=float, default=d["alpha"], help="CEM smoothing (cem_alpha)")
    g.add_argument("--particles", type=int, default=d["particles"], help="particles per candidate (num_particles)")
    g = p.add_argument_group("model (mbrl.models.GaussianMLP in OneDTransitionRewardModel, trained by ModelTrainer)")
    g.add_argument("--ensemble-size", type=int, default=d["ensemble_size"], help="ensemble members")
    g.add_argument("--num-elites", type=int, default=d["num_elites"], help="elite members used to plan")
    g.add_argument("--num-layers", type=int, default=d["num_layers"], help="hidden layers")
    g.add_argument("--hid-size", type=int, default=d["hid_size"], help="hidden width")
    g.add_argument("--lr", type=float, default=d["lr"], help="Adam lr (model_lr)")
    g.add_argument("--weight-decay", type=float, default=d["weight_decay"], help="Adam weight decay (model_wd)")
    g.add_argument("--batch-size", type=int, default=d["batch_size"], help="model batch size (model_batch_size)")
    g.add_argument("--epochs", type=int, default=d["epochs"], help="max epochs per update (num_epochs_train_model; 0 = no cap)")
    g.add_argument("--patience", type=int, default=d["patience"], help="early-stopping patience in epochs")
    g.add_argument("--validation-ratio", type=float, default=d["validation_ratio"],
                   help="held-out fraction (0: mbrl scores on the training data)")
    g = p.add_argument_group("--speed")
    g.add_argument("--speed", action="store_true", help="time the planners instead of running PETS")
    g.add_argument("--speed-ensemble-size", type=int, default=5,
                   help="members of both models when timing (ours has 5; every member is an elite)")
    g.add_argument("--repeats", type=int, default=3, help="timed planning calls per row (median)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    from domino.envs import UnknownEnvError, env_info
    from domino.runs import RunDirError

    try:
        env_info(args.env)
        if args.speed:
            result = speed(args)
            print(format_speed(result))
            if args.out:
                from domino.utils import atomic_write_text

                atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
            return 0
        if not args.out:
            raise PeerError("--out RUN_DIR is required (or --speed)")
        if args.eval_every < 1:
            raise PeerError(f"--eval-every must be >= 1, got {args.eval_every}")
        iterations_for(args.steps, args.episodes_per_iteration, args.episode_length)
        check_run_dir(Path(args.out))
        run(args)
        return 0
    except (PeerError, UnknownEnvError, RunDirError) as exc:
        print(f"peer_pets.py: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] in ("mbrl", "hydra", "omegaconf", "termcolor", "tqdm"):
            print(f"peer_pets.py: error: {exc} (mbrl-lib lives in its own venv: see benchmarks/peer_pets.py's docstring)",
                  file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
