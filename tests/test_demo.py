"""`domino demo`'s table (issue 23, item 5): the oracle ceiling is the best of the oracle's seeds per setting
(``normalised_scores(ceiling="best")``), the headline leads with the test IQM, and a normalised score above 1 is
printed with a note saying where and by how much. Fixture run directories are written by hand (no training)."""

from __future__ import annotations

from pathlib import Path

import pytest

from domino.experiments.demo import demo_headline, demo_markdown
from domino.experiments.report import normalised_scores, scores_markdown
from test_report import ENV, S1, S2, T1, T2, write_run

T3 = "mass=0.9,length=1.1"


def _oracle_and_random(root: Path) -> None:
    """Three oracle seeds, seed 0 failing S2 (-1340, as the `demo` preset's CEM oracle did on one corner)."""
    write_run(root, "oracle", 0, [{S1: -100.0, S2: -1340.0}], [-250.0], [{T1: -200.0, T2: -300.0}])
    write_run(root, "oracle", 1, [{S1: -120.0, S2: -400.0}], [-200.0], [{T1: -150.0, T3: -250.0}])
    write_run(root, "oracle", 2, [{S1: -110.0, S2: -500.0}], [-230.0], [{T3: -230.0}])
    write_run(root, "random", 0, [{S1: -1100.0, S2: -1400.0}], [-1250.0], [{T1: -1200.0, T2: -1300.0}])


def test_best_of_seeds_ceiling_by_hand(tmp_path: Path) -> None:
    _oracle_and_random(tmp_path)
    write_run(tmp_path, "domino", 0, [{S1: -1700.0, S2: -1700.0}, {S1: -600.0, S2: -900.0}], [-1500.0, -275.0],
              [None, {T1: -250.0, T2: -300.0}])
    (best,) = normalised_scores(tmp_path, ceiling="best")[ENV]
    oracle = best["baselines"]["oracle"]
    assert oracle["ceiling"] == "best" and oracle["seeds"] == [0, 1, 2]
    assert oracle["test_by_setting"] == {S1: -100.0, S2: -400.0}  # per setting the best seed: 0 on S1, 1 on S2
    assert oracle["test_by_setting_mean"] == pytest.approx({S1: -110.0, S2: -2240.0 / 3})
    assert oracle["test_ceiling"] == -250.0  # mean of the bests (-100, -400)
    assert oracle["train_by_setting"] == {T1: -150.0, T2: -300.0, T3: -230.0}  # per train setting, seeds that have it
    e = best["methods"]["domino"]
    # S1: (-600 + 1100) / (-100 + 1100) = 0.5; S2: (-900 + 1400) / (-400 + 1400) = 0.5
    assert e["test_scores"] == [[0.5, 0.5]] and e["test_norm_mean"][0] == 0.5 and e["test_iqm"][0] == 0.5
    # train: T1 (-250 + 1200) / (-150 + 1200) = 950 / 1050, T2 (-300 + 1300) / (-300 + 1300) = 1
    assert e["train_scores"] == [pytest.approx((950 / 1050 + 1.0) / 2)]
    # the default (every other report): the seed means; S2's ceiling -746.67 -> 500 / 653.33
    (mean,) = normalised_scores(tmp_path)[ENV]
    assert "test_ceiling" not in mean["baselines"]["oracle"] and mean["baselines"]["oracle"]["ceiling"] == "mean"
    assert mean["methods"]["domino"]["test_scores"][0] == pytest.approx([500 / 990, 500 / (1400 - 2240 / 3)])
    with pytest.raises(ValueError, match="ceiling must be one of mean, best"):
        normalised_scores(tmp_path, ceiling="max")
    # the ceiling row of the table, labelled as such, with the seed mean beside it
    text = scores_markdown(best, iqm_first=True)
    assert "| oracle ceiling: best of 3 seeds per setting | 3 | – | -250.0 (seed mean -428.3 ± 207.1) | 1 (def.) |" in text
    assert "| setting | oracle best of 3 (seed mean ± std) | random | domino |" in text
    assert f"| {S2} | -400.0 (-746.7 ± 421.5) | -1400.0 ± 0.0 | -900.0 ± 0.0 (0.50) |" in text
    assert "with the best oracle seed per setting (the ceiling) and the random seed mean at this budget" in text


def test_a_mean_above_one_is_explained(tmp_path: Path) -> None:
    _oracle_and_random(tmp_path)
    # S1: (-90 + 1100) / 1000 = 1.01; S2: (-290 + 1400) / 1000 = 1.11 -> mean 1.06
    write_run(tmp_path, "domino", 0, [{S1: -1700.0, S2: -1700.0}, {S1: -90.0, S2: -290.0}], [-1500.0, -200.0],
              [None, {T1: -250.0, T2: -300.0}])
    # tmcl: S1 1.02, S2 0.5 -> mean 0.76: a setting above 1, the mean not
    write_run(tmp_path, "tmcl", 0, [{S1: -1700.0, S2: -1700.0}, {S1: -80.0, S2: -900.0}], [-1500.0, -200.0],
              [None, {T1: -250.0, T2: -300.0}])
    (group,) = normalised_scores(tmp_path, ceiling="best")[ENV]
    assert group["methods"]["domino"]["test_norm_mean"][0] == pytest.approx(1.06)
    head = demo_headline(group)
    assert ("Note: domino's test normalised mean 1.060 is above 1 because it beat the best of the oracle's 3 seeds there "
            f"on: {S1} 1.010 (return -90.0 vs -100.0, +10.0); {S2} 1.110 (return -290.0 vs -400.0, +110.0).") in head
    assert (f"Note: tmcl scores above 1 where it beat the best of the oracle's 3 seeds there: {S1} 1.020 "
            "(return -80.0 vs -100.0, +20.0).") in head
    # no score above 1: no note
    (plain,) = normalised_scores([p for p in (tmp_path / "pendulum-m-l").iterdir() if "domino" not in p.name
                                  and "tmcl" not in p.name] + [write_run(tmp_path, "vanilla", 0,
                                  [{S1: -600.0, S2: -900.0}], [-300.0])], ceiling="best")[ENV]
    assert "Note:" not in demo_headline(plain)


def test_headline_and_table_lead_with_the_iqm(tmp_path: Path) -> None:
    _oracle_and_random(tmp_path)
    # scores S1 0.5, S2 0.9: mean 0.7; with two settings the IQM is their mean too
    runs = {"domino": write_run(tmp_path, "domino", 0, [{S1: -600.0, S2: -500.0}], [-300.0])}
    runs.update({f"oracle-s{s}" if s else "oracle": tmp_path / "pendulum-m-l" / f"oracle-demo-s{s}" for s in range(3)})
    runs["random"] = tmp_path / "pendulum-m-l" / "random-demo-s0"
    text = demo_markdown(runs, "demo")
    lines = text.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("Headline"))
    assert lines[first].startswith("Headline (normalised: 0 = random, 1 = the oracle's ceiling = the best of its 3 "
                                   "seeds per setting; iteration 0, 1 seed per method)")
    bullets = [line for line in lines[first + 1:] if line.startswith("- ")][:3]
    assert bullets == ["- test IQM over the 2 test settings (the robust statistic): domino 0.70",
                       "- train-split normalised mean: domino 0.90",  # (-300 + 1250) / (-200 + 1250): the best seed's split mean
                       "- test normalised mean: domino 0.70"]
    header = next(line for line in lines if line.startswith("| method |"))
    assert header.index("test IQM") < header.index("test normalised mean")
    assert text.index("Headline") < text.index("| method |")
    # every other report keeps the mean before the IQM
    (group,) = normalised_scores(tmp_path)[ENV]
    plain = scores_markdown(group).splitlines()
    assert next(line for line in plain if line.startswith("| method |")).index("test normalised mean") < \
        next(line for line in plain if line.startswith("| method |")).index("test IQM")
