"""Run config: presets, dotted overrides, validation, YAML round trip."""

import dataclasses

import pytest
import yaml

from domino import config as C


def test_paper_preset_is_the_appendix():
    cfg = C.build_config("pendulum-m-l", "domino", "paper")
    # appendix D.1 / D.3 / D.4 values
    assert (cfg.iterations, cfg.collect.episodes, cfg.collect.episode_length) == (10, 10, 200)
    assert (cfg.planner.optimizer.population, cfg.planner.optimizer.horizon) == (200, 30)
    m = cfg.model
    assert (m.lr, m.batch_size, m.epochs, m.num_heads, m.context_dim) == (1e-4, 256, 50, 3, 10)
    assert (m.history, m.future, m.tau_traj, m.tau_cross) == (10, 5, 0.004, 0.1)
    assert (m.hidden_size, m.num_layers) == (200, 4)
    # N defaults to the number of confounders of the env
    assert m.num_contexts == 2
    assert C.build_config("crippledant-m-d", "domino", "paper").model.num_contexts == 3


def test_reference_code_preset_differs_where_the_release_does():
    ref = C.build_config("hopper-m-d", "tmcl", "reference-code")
    assert ref.model.lr == 1e-3 and ref.collect.episodes == 20
    assert C.episode_length(ref.collect.episode_length, ref.env) == 500
    assert C.episode_length(ref.collect.episode_length, "halfcheetah-m-d") == 1000
    assert (ref.planner.particles, ref.model.ensemble_size) == (20, 5)


@pytest.mark.parametrize("preset", C.list_presets())
def test_every_preset_builds_for_every_method(preset):
    for method in ("vanilla", "cadm", "tmcl", "mino", "domino"):
        cfg = C.build_config("pendulum-m-l", method, preset)
        assert cfg.preset == preset and C.preset_description(preset)


def test_overrides_keep_types_and_reject_bad_keys():
    over = C.parse_overrides(["planner.horizon=7", "model.lr=3e-4", "eval.settings=grid", "collect.episode_length=env"])
    cfg = C.build_config("pendulum-m-l", "domino", "smoke", 0, over)
    assert cfg.planner.optimizer.horizon == 7 and cfg.model.lr == 3e-4 and cfg.eval.settings == "grid"
    assert C.episode_length(cfg.collect.episode_length, cfg.env) == 200
    bad = {
        "planner.nope=1": "valid planner keys",
        "planner.horizon=1.5": "planner.horizon: expected an integer",
        "planner.precision=fp16": "fp32, high, medium, bf16",  # the agent's PRECISIONS
        "model.nope=1": "valid fields",
        "model.num_contexts=0": "num_contexts",
        "model.context_dim=0": "context_dim",
        "nosuch=1": "valid keys",
        "planner.elites=500": "elites",
    }
    for item, needle in bad.items():
        with pytest.raises(C.ConfigError, match=needle):
            C.build_config("pendulum-m-l", "domino", "smoke", 0, C.parse_overrides([item]))
    for item in ("x", "=3", "a..b=1"):
        with pytest.raises(C.ConfigError, match="malformed"):
            C.parse_overrides([item])
    with pytest.raises(C.ConfigError, match="valid presets: .*smoke"):
        C.build_config("pendulum-m-l", "domino", "nope")
    with pytest.raises(C.ConfigError, match="valid methods"):
        C.build_config("pendulum-m-l", "nope", "smoke")


def test_yaml_round_trip_is_exact():
    cfg = C.build_config("halfcheetah-m-d", "mino", "fast", 3, C.parse_overrides(["model.encoder_hidden=[8,8,8]"]))
    text = yaml.safe_dump(C.to_dict(cfg))
    back = C.from_dict(yaml.safe_load(text))
    assert C.to_dict(back) == C.to_dict(cfg)
    assert dataclasses.asdict(back.planner) == dataclasses.asdict(cfg.planner)
    with pytest.raises(C.ConfigError):
        C.from_dict({**C.to_dict(cfg), "surprise": 1})


def test_issue8_options_are_validated_with_their_valid_values_and_default_to_today():
    from domino.methods import ModelConfig, model_config

    m = ModelConfig()
    assert (m.positive, m.anchor_padding, m.head_assignment, m.holdout_fraction) == ("any", "pad", "epoch_shared", 0.0)
    assert (m.patience, m.improvement_threshold) == (5, 0.01)
    bad = {
        "positive": ("nearby", "any, other_window, other_episode"),
        "anchor_padding": ("none", "pad, full"),
        "head_assignment": ("per_step", "epoch_shared, batch_per_member"),
        "holdout_fraction": (1.0, r"\[0, 1\)"),
        "patience": (0, "patience must be an integer >= 1"),
        "improvement_threshold": (-0.1, "improvement_threshold must be >= 0"),
    }
    for name, (value, needle) in bad.items():
        with pytest.raises(ValueError, match=needle):
            model_config("domino", **{name: value})
        with pytest.raises(C.ConfigError, match=needle):
            C.build_config("pendulum-m-l", "domino", "smoke", 0, {f"model.{name}": value})
    cfg = C.build_config("pendulum-m-l", "tmcl", "smoke", 0, C.parse_overrides(
        ["model.positive=other_window", "model.head_assignment=batch_per_member", "model.holdout_fraction=0.2"]))
    assert cfg.model.positive == "other_window" and cfg.model.holdout_fraction == 0.2


def test_eval_every_schedule_validation_and_run_identity():
    cfg = C.build_config("pendulum-m-l", "domino", "smoke", 0, {"eval.every": 3})
    assert [cfg.eval.evaluates(i, 7) for i in range(7)] == [False, False, True, False, False, True, True]
    assert [C.build_config("pendulum-m-l", "domino", "smoke").eval.evaluates(i, 3) for i in range(3)] == [True] * 3
    for bad in (0, -1, 1.5):
        with pytest.raises(C.ConfigError, match="eval.every"):
            C.build_config("pendulum-m-l", "domino", "smoke", 0, {"eval.every": bad})
    plain = C.build_config("pendulum-m-l", "domino", "smoke")
    assert "every" not in C.to_dict(plain)["eval"] and C.to_dict(cfg)["eval"]["every"] == 3
    assert C.from_dict(C.to_dict(cfg)) == cfg and C.from_dict(C.to_dict(plain)) == plain
    assert C.run_identity(C.to_dict(cfg)) == C.run_identity(C.to_dict(plain))  # a run directory takes either
    assert C.same_run(cfg, plain) and C.preset_of(cfg) == "smoke"
    other = C.build_config("pendulum-m-l", "domino", "smoke", 0, {"eval.train_episodes": 3})
    assert C.run_identity(C.to_dict(other)) != C.run_identity(C.to_dict(plain)) and not C.same_run(other, plain)


def test_eval_settings_groups_is_valid_and_the_reference_code_protocol():
    ref = C.build_config("pendulum-m-l", "domino", "reference-code")
    assert (ref.eval.settings, ref.eval.episodes_per_setting) == ("groups", 10)
    assert C.build_config("pendulum-m-l", "domino", "paper").eval.settings == "grid"
    with pytest.raises(C.ConfigError, match="grid, corners, groups"):
        C.build_config("pendulum-m-l", "domino", "smoke", 0, {"eval.settings": "edges"})


# -- config.yaml files already on disk ----------------------------------------------------------------------------
# tests/data/run_configs/*.yaml were written (runs.write_config of to_dict(build_config(...))) by the code before the
# typed config spine (commit 1680029: RunConfig.model a dict, PlannerConfig a CEMConfig subclass); docs/paper_model's
# is a committed run directory's. Each must load and compare equal to what the same command builds now, so the run
# directory's "another config" check never fires on an old run directory.
RUN_CONFIGS = {  # file -> (env, method, preset, seed, --set)
    "tests/data/run_configs/domino-smoke.yaml": ("pendulum-m-l", "domino", "smoke", 0, []),
    "tests/data/run_configs/ria-reference-code.yaml": ("pendulum-m-l", "ria", "reference-code", 3,
                                                       ["model.ria_head=linear", "planner.horizon=12"]),
    "tests/data/run_configs/tmcl-learn.yaml": ("cartpoleswingup-f-l", "tmcl", "learn", 1,
                                               ["model.lr=1", "planner.alpha=0", "collect.episode_length=env"]),
    "tests/data/run_configs/mino-fast.yaml": ("halfcheetah-m-d", "mino", "fast", 2,
                                              ["model.encoder_hidden=[8,8,8]", "model.weight_decay=[0,0,0,0,0]"]),
    "tests/data/run_configs/oracle-learn.yaml": ("pendulum-m-l", "oracle", "learn", 0, []),
    "tests/data/run_configs/random-smoke.yaml": ("pendulum-m-l", "random", "smoke", 5, ["model.lr=1e-3"]),
    "docs/paper_model/config.yaml": ("pendulum-m-l", "domino", "paper-model", 0, []),
}
# where the text written today differs from the old file: model floats given as integers on the command line were
# kept as integers in the old model dict (``lr: 1``) and are floats now, as every other section's (``lr: 1.0``)
TEXT_DIFFERS = {"tests/data/run_configs/tmcl-learn.yaml": {"  lr: 1": "  lr: 1.0"},
                "tests/data/run_configs/mino-fast.yaml": {"  - 0": "  - 0.0"}}


@pytest.mark.parametrize("path", list(RUN_CONFIGS))
def test_old_config_yaml_loads_and_equals_what_the_same_command_builds(path):
    from pathlib import Path

    from domino.runs import config_diff

    root = Path(__file__).resolve().parents[1]
    text = (root / path).read_text()
    saved = yaml.safe_load(text)
    env, method, preset, seed, sets = RUN_CONFIGS[path]
    built = C.build_config(env, method, preset, seed, C.parse_overrides(sets))
    loaded = C.from_dict(saved)
    assert loaded == built
    assert config_diff(saved, C.to_dict(built)) == [] and C.to_dict(loaded) == saved  # the run-directory check
    assert list(C.to_dict(built)) == list(saved) and all(
        list(C.to_dict(built)[k]) == list(saved[k]) for k in saved if isinstance(saved[k], dict))  # same layout
    expected = text
    for old, new in TEXT_DIFFERS.get(path, {}).items():
        expected = "\n".join(new if line == old else line for line in expected.split("\n"))
    assert yaml.safe_dump(C.to_dict(built), sort_keys=False) == expected


def test_one_trip_into_typed_sections():
    from domino.methods import ModelConfig
    from domino.planning import CEMConfig, PlannerConfig

    cfg = C.build_config("pendulum-m-l", "domino", "smoke", 0, C.parse_overrides(["model.lr=1", "planner.alpha=0"]))
    assert isinstance(cfg.model, ModelConfig) and cfg.model.method == "domino" and cfg.model.lr == 1.0
    assert isinstance(cfg.model.lr, float) and isinstance(cfg.model.encoder_hidden, tuple)
    assert isinstance(cfg.planner, PlannerConfig) and not isinstance(cfg.planner, CEMConfig)
    assert isinstance(cfg.planner.optimizer, CEMConfig) and cfg.planner.optimizer.alpha == 0.0
    assert C.build_config("pendulum-m-l", "random", "smoke").model is None
    # one list per value, owned by the module that uses it: the agent's precisions (``high`` included)
    assert C.build_config("pendulum-m-l", "domino", "smoke", 0, {"planner.precision": "high"}).planner.precision == "high"
    # a config changed after it was built is checked again, each value naming its key
    cfg.planner.optimizer.alpha = 1.5
    with pytest.raises(C.ConfigError, match=r"planner.alpha must be in \[0, 1\)"):
        C.validate(cfg)
    cfg.planner.optimizer.alpha, cfg.model.lr = 0.1, "x"
    with pytest.raises(C.ConfigError, match="model.lr: expected a float, got 'x'"):
        C.validate(cfg)


def test_presets_compose_by_extends(tmp_path):
    assert C.load_preset("paper-model") == {**C.load_preset("learn"), "model.hidden_size": 200}
    (tmp_path / "a.yaml").write_text("extends: b\nplanner:\n  horizon: 7\n")
    (tmp_path / "b.yaml").write_text("planner:\n  horizon: 9\n  population: 32\n")
    assert C.load_preset("a", tmp_path) == {"planner.horizon": 7, "planner.population": 32}
    (tmp_path / "b.yaml").write_text("extends: a\n")
    with pytest.raises(C.ConfigError, match="extends itself: a -> b -> a"):
        C.load_preset("a", tmp_path)
    (tmp_path / "b.yaml").write_text("extends: nope\n")
    with pytest.raises(C.ConfigError, match="unknown preset 'nope'"):
        C.load_preset("a", tmp_path)


def test_preset_names_are_case_insensitive_with_a_did_you_mean():
    from domino.training.ppo import build_ppo_config

    assert C.build_config("pendulum-m-l", "domino", "SMOKE", 0).preset == "smoke"  # stored as the file's name
    assert C.to_dict(C.build_config("pendulum-m-l", "domino", "Paper-Model", 0)) == C.to_dict(
        C.build_config("pendulum-m-l", "domino", "paper-model", 0))
    with pytest.raises(C.ConfigError, match="did you mean 'paper-model'"):
        C.build_config("pendulum-m-l", "domino", "paper-modle", 0)
    assert build_ppo_config("pendulum-m-l", "SMOKE", 0).preset == "smoke"
    with pytest.raises(C.ConfigError, match="unknown PPO preset 'nope'"):
        build_ppo_config("pendulum-m-l", "nope", 0)


def test_preset_of_names_the_preset_a_variant_equals():
    """paper-model + full epochs is `mujoco` field for field; its own preset comes first; a real change is none."""
    full = C.build_config("hopper-m-d", "vanilla", "paper-model", 2, {"model.max_batches_per_epoch": 0})
    assert C.preset_of(full) == "mujoco" and C.same_run(full, C.build_config("hopper-m-d", "vanilla", "mujoco", 2))
    assert not C.same_run(full, C.build_config("hopper-m-d", "vanilla", "mujoco", 1))  # the seed is part of the run
    assert C.preset_of(C.build_config("hopper-m-d", "vanilla", "paper-model", 0)) == "paper-model"
    assert C.preset_of(C.build_config("hopper-m-d", "vanilla", "paper-model", 0, {"planner.horizon": 31})) is None
    # a reference agent has no model: at `mujoco` it is the same run as at `paper-model`, its preset first
    oracle = C.build_config("hopper-m-d", "oracle", "mujoco", 0)
    assert C.same_run(oracle, C.build_config("hopper-m-d", "oracle", "paper-model", 0)) and C.preset_of(oracle) == "mujoco"
