"""The installed package is the tested one: the wheel carries every data file under src/domino (presets, PPO
presets, MJCF assets). Every other test runs from the editable install, which sees the source tree."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]


def data_files() -> list[str]:
    """Every non-.py file of the package, as a path inside the wheel (``domino/presets/ppo/smoke.yaml``)."""
    src = ROOT / "src"
    try:
        listed = subprocess.run(["git", "ls-files", "domino"], cwd=src, capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: the tree minus build leftovers
        listed = [str(p.relative_to(src)) for p in (src / "domino").rglob("*") if p.is_file() and "__pycache__" not in p.parts]
    return sorted(name for name in listed if not name.endswith((".py", ".pyc")))


def test_the_code_loads_only_listed_data_files():
    from domino import config as C
    from domino.training import ppo

    names = data_files()
    assert {f"domino/presets/{p}.yaml" for p in C.list_presets()} <= set(names)
    assert {f"domino/presets/ppo/{p}.yaml" for p in ppo.list_ppo_presets()} <= set(names)
    assert "domino/envs/assets/half_cheetah.xml" in names


def test_the_wheel_carries_every_data_file(tmp_path):
    tree = tmp_path / "tree"  # a copy: building in the checkout would leave build/ and *.egg-info there
    tree.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, tree / name)
    shutil.copytree(ROOT / "src", tree / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", str(tree),
                    "-w", str(tmp_path / "dist")], check=True, capture_output=True, text=True, timeout=600)
    (wheel,) = (tmp_path / "dist").glob("domino-*.whl")
    inside = set(zipfile.ZipFile(wheel).namelist())
    missing = [name for name in data_files() if name not in inside]
    assert not missing, f"the wheel lacks {missing}: add them to [tool.setuptools.package-data] in pyproject.toml"
