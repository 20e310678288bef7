"""The preset files: ``<name>.yaml`` here for the model-based loop, ``ppo/<name>.yaml`` for PPO.

Light on purpose (pathlib only): the CLI lists the presets in its ``--help`` without importing torch.
Loading and composing a preset is :func:`domino.config.load_preset`.
"""

from __future__ import annotations

from pathlib import Path

PRESET_DIR = Path(__file__).parent
PPO_PRESET_DIR = PRESET_DIR / "ppo"


def list_presets(directory: Path = PRESET_DIR) -> list[str]:
    """The preset names in ``directory``: its ``*.yaml`` file stems, sorted."""
    return sorted(p.stem for p in Path(directory).glob("*.yaml"))


def list_ppo_presets() -> list[str]:
    """The PPO preset names (``ppo/*.yaml``)."""
    return list_presets(PPO_PRESET_DIR)
