"""A PPO run directory's files as PPO reads them (the contract itself: ``domino.runs``): its kind, its
``config.yaml``, its checkpoint, and whether a requested config may resume it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from domino import config as C
from domino import runs
from domino.runs import CHECKPOINT, CONFIG, RunDirError, load_checkpoint
from domino.training.ppo.config import PPOConfig, ppo_from_dict, ppo_to_dict


def is_ppo_run(run_dir: str | Path) -> bool:
    """True where ``run_dir/config.yaml`` says ``kind: ppo``."""
    path = Path(run_dir) / CONFIG
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(data, dict) and data.get("kind") == "ppo"


def load_ppo_config(run_dir: str | Path) -> PPOConfig:
    """A PPO run directory's ``config.yaml``; RunDirError (one line) for a missing, corrupt or other kind of run."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDirError(f"run directory {str(run_dir)!r} does not exist")
    path = run_dir / CONFIG
    if not path.exists():
        raise RunDirError(f"{str(run_dir)!r} is not a run directory (no {CONFIG})")
    try:
        data = yaml.safe_load(path.read_text())
        _refuse_other_kinds(run_dir, data)
        if not isinstance(data, dict) or data.get("kind") != "ppo":
            raise ValueError("not a PPO run config (no `kind: ppo`)")
        return ppo_from_dict(data)
    except (yaml.YAMLError, ValueError, UnicodeDecodeError) as exc:
        raise RunDirError(f"corrupt {path}: {str(exc).splitlines()[0]}") from exc
    except OSError as exc:
        raise RunDirError(f"cannot read {path}: {exc.strerror or exc}") from exc


def _refuse_other_kinds(run_dir: Path, data: Any) -> None:
    """RunDirError naming the command that made ``run_dir`` where its config is a reference-agent or model-based one."""
    if not isinstance(data, dict) or data.get("kind") is not None:
        return
    if C.is_baseline(str(data.get("method"))):
        raise RunDirError(f"{str(run_dir)!r} is a {data['method']!r} reference-agent run directory (made by "
                          f"`domino baseline`), not a PPO one; give `domino train-ppo` another --out")
    if "method" in data and "planner" in data:
        raise RunDirError(f"{str(run_dir)!r} is a model-based run directory (made by `domino train` or `domino "
                          f"baseline`), not a PPO one: resume it with `domino train --out {run_dir}`; to condition "
                          f"PPO on its encoder, give it as `domino train-ppo --env ENV --encoder {run_dir}` with "
                          f"another --out")


def load_ppo_checkpoint(run_dir: Path) -> dict | None:
    """``checkpoint.pt`` of a PPO run (None: no completed iteration); RunDirError for another kind of checkpoint."""
    ckpt = load_checkpoint(run_dir)
    if ckpt is not None and (ckpt.get("kind") != "ppo" or not isinstance(ckpt.get("learner"), dict)):
        raise RunDirError(f"{run_dir / CHECKPOINT} is not a PPO checkpoint; rerun with --restart to start over")
    return ckpt


def saved_config(cfg: PPOConfig, run_dir: Path) -> PPOConfig | None:
    """The saved config of ``run_dir`` (None: a fresh run); RunDirError for another one (``total_steps`` may
    differ: more extends, fewer is refused by the caller). Writes nothing."""
    if not (run_dir / CONFIG).exists():
        return None
    saved_cfg = load_ppo_config(run_dir)
    saved, wanted = ppo_to_dict(saved_cfg), ppo_to_dict(cfg)
    diff = runs.config_diff({**saved, "total_steps": None}, {**wanted, "total_steps": None}, opaque=("encoder_config",))
    if diff:
        raise RunDirError(f"run directory {str(run_dir)!r} was made with another PPO config ({len(diff)} difference(s), "
                          f"saved vs requested: {'; '.join(diff)}); use another --out, or `--out {run_dir}` alone to resume it")
    return saved_cfg
