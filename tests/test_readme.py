"""The README stays true to the code: its preset and method tables are the generated ones."""

from pathlib import Path

from domino.config import preset_table
from domino.methods import METHOD_TABLE

README = (Path(__file__).parents[1] / "README.md").read_text()


def test_preset_table_is_current():
    assert preset_table() in README


def test_method_table_is_current():
    table = "\n".join(line for line in METHOD_TABLE.splitlines() if line.startswith("|"))
    assert table in README


def test_readme_names_the_two_commands():
    assert "make demo" in README and "make test" in README
