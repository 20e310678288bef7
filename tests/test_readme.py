"""The README and docs/ stay true to the code: the generated preset and method tables are the current ones,
the README fits a screen, its Python quickstart runs, and every relative link points at a file."""

import os
import re
import subprocess
import sys
from pathlib import Path

from domino.config import preset_table
from domino.methods import METHOD_TABLE

ROOT = Path(__file__).parents[1]
DOCS = ROOT / "docs"
README = (ROOT / "README.md").read_text()
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def test_preset_table_is_current():
    assert preset_table() in (DOCS / "presets.md").read_text()


def test_method_table_is_current():
    table = "\n".join(line for line in METHOD_TABLE.splitlines() if line.startswith("|"))
    assert table in (DOCS / "methods.md").read_text()


def test_readme_names_the_two_commands():
    assert "make demo" in README and "make test" in README


def test_readme_fits_a_screen():
    assert len(README.splitlines()) <= 250


def _without_code(text: str) -> str:
    """The text outside fenced code blocks (a link inside one is not a link)."""
    return re.sub(r"^(```|~~~).*?^\1[^\n]*$", "", text, flags=re.M | re.S)


def _relative_links(path: Path) -> list[str]:
    links = LINK.findall(_without_code(path.read_text()))
    return [link for link in links if not re.match(r"^[a-z][a-z0-9+.-]*:", link) and not link.startswith("#")]


def test_every_relative_link_points_at_a_file():
    pages = [ROOT / "README.md", *sorted(DOCS.rglob("*.md"))]
    assert len(pages) > 10
    broken = []
    for page in pages:
        for link in _relative_links(page):
            target = (page.parent / link.split("#")[0]).resolve()
            if not target.exists():
                broken.append(f"{page.relative_to(ROOT)}: {link}")
    assert not broken, "\n".join(broken)


def test_the_link_checker_sees_a_broken_link(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("[ok](page.md) [gone](missing.md) ![img](figures/x.png) [web](https://example.org) [anchor](#a)\n"
                    "```\n[in code](nowhere.md)\n```\n")
    assert _relative_links(page) == ["page.md", "missing.md", "figures/x.png"]


def test_python_quickstart_runs(tmp_path):
    block = re.search(r"^## Python quickstart\n.*?^```python\n(.*?)^```", README, flags=re.M | re.S)
    assert block, "README.md has a ```python block under '## Python quickstart'"
    code = block.group(1)
    assert 'build_config("pendulum-m-l", "domino", "smoke", 0)' in code and "evaluate_run" in code
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "runs" / "quickstart" / "metrics.jsonl").is_file()
