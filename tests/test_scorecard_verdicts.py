"""How far a scorecard's verdict holds: a best value that is not the best at another resolution
or in another part of the case is marked, never shown as a clean win; a card's ranking against
a reference card is a rank correlation per case (issue 39, parts 1-2)."""
import math

import pandas as pd
import pytest

from shiftbench import scorecard

import command


def _card(rows):
    """A scorecard from (case, headline, dx, label, value) rows, ranked as the report ranks."""
    out = []
    for (case, headline, dx), group in pd.DataFrame(
            rows, columns=["case", "headline", "dx", "label", "value"]).groupby(
            ["case", "headline", "dx"], sort=False):
        order = group["value"].abs().rank(method="min")
        for r, rank in zip(group.itertuples(), order):
            out.append({"case": case, "headline": headline, "metric": headline, "unit": "%",
                        "doc": "", "relative": True, "lower_is_better": True, "dx": dx,
                        "label": r.label, "value": r.value, "spread": 0.0, "repeats": 1,
                        "status": "completed", "non_finite": False, "free_surface": "none",
                        "relative_cpu": 1.0, "busy": False, "rank": float(rank),
                        "ranked": len(group)})
    return pd.DataFrame(out)


def test_a_winner_that_changes_with_the_resolution_is_marked():
    card = _card([("drop", "e", 0.05, "a", 0.1), ("drop", "e", 0.05, "b", 0.2),
                  ("drop", "e", 0.025, "a", 0.3), ("drop", "e", 0.025, "b", 0.2),
                  ("vortex", "e", 0.05, "a", 0.1), ("vortex", "e", 0.05, "b", 0.2),
                  ("vortex", "e", 0.025, "a", 0.05), ("vortex", "e", 0.025, "b", 0.2)])
    assert scorecard.flips(card) == {("drop", "e", "b")}  # b wins at 0.025 only
    text = scorecard.markdown(card)
    matrix = text.split("## Every resolution")[0]
    row_b = next(line for line in matrix.splitlines() if line.startswith("| `b`"))
    row_a = next(line for line in matrix.splitlines() if line.startswith("| `a`"))
    assert "#1/2 ‡" in row_b and "‡" not in row_a
    assert "not a clean win" in text


def test_a_winner_that_changes_with_a_case_variant_is_marked():
    """Taylor-Green in two pressure forms: two parts of one case."""
    card = _card([("taylor_green", "e", 0.02, "a", 0.1), ("taylor_green", "e", 0.02, "b", 0.2),
                  ("taylor_green[pressure_force=sum]", "e", 0.02, "a", 0.3),
                  ("taylor_green[pressure_force=sum]", "e", 0.02, "b", 0.2)])
    assert scorecard.flips(card) == {("taylor_green", "e", "a"),
                                     ("taylor_green[pressure_force=sum]", "e", "b")}


def test_the_ranking_against_a_reference_is_a_rank_correlation_per_case():
    coarse = _card([("drop", "e", 0.1, m, v) for m, v in zip("abcd", (0.1, 0.2, 0.3, 0.4))]
                   + [("tank", "p", 0.1, m, v) for m, v in zip("abcd", (0.4, 0.3, 0.2, 0.1))])
    fine = _card([("drop", "e", 0.05, m, v) for m, v in zip("abcde", (1, 2, 3, 4, 5))]
                 + [("drop", "e", 0.01, m, v) for m, v in zip("abcd", (1, 2, 4, 3))]
                 + [("tank", "p", 0.05, m, v) for m, v in zip("abc", (1, 2, 3))])
    table = scorecard.agreement(coarse, fine).set_index("case")
    # each at its finest: the reference's dx 0.01 (a, b, d, c)
    assert table.loc["drop", "spearman"] == pytest.approx(0.8)
    assert table.loc["drop", "methods"] == 4 and table.loc["drop", "dx_reference"] == 0.01
    assert table.loc["tank", "spearman"] == pytest.approx(-1.0)  # reversed, three in common
    text = scorecard.agreement_markdown(scorecard.agreement(coarse, fine), "ref.csv")
    assert "drop: rank correlation 0.80" in text and "tank: rank correlation -1.00" in text
    two = _card([("drop", "e", 0.1, m, v) for m, v in zip("ab", (0.1, 0.2))])
    assert math.isnan(scorecard.agreement(two, fine)["spearman"].iloc[0])  # too few to say


@pytest.mark.parametrize("content", [None, "a,b\n1,2\n"], ids=["missing", "other_table"])
def test_a_ranking_reference_that_is_no_scorecard_is_refused_before_any_run(tmp_path, content):
    ref = tmp_path / "ref.csv"
    if content is not None:
        ref.write_text(content)
    out = command.shiftbench("suite", "table2", "--profile", "smoke", "--ranking-reference", ref,
                             "--output", tmp_path / "o", timeout=120)
    assert out.returncode == 2 and "--ranking-reference" in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_the_pareto_front_keeps_the_points_none_beats():
    from shiftbench.report import pareto_front
    points = [(1.0, 5.0), (1.2, 3.0), (1.1, 6.0), (2.0, 3.0), (3.0, 1.0), (0.9, 9.0)]
    assert pareto_front(points) == [5, 0, 1, 4]  # by increasing cost


def test_the_scorecard_shows_what_each_method_costs_in_conservation():
    card = _card([("drop", "e", 0.1, "a", 0.1), ("drop", "e", 0.1, "b", 0.2),
                  ("jet", "p", 0.1, "a", 0.1), ("jet", "p", 0.1, "b", 0.2)])
    card["volume_drift"] = [0.012, -0.0004, 0.05, 0.06]
    card["mass_drift"] = [0.0, 0.0, 0.0, 0.3]  # b's jet grew: an inflow, nothing to read
    text = scorecard.markdown(card)
    section = text.split("## What each method costs in conservation")[1].split("## Every")[0]
    row_a = next(line for line in section.splitlines() if line.startswith("| `a`"))
    row_b = next(line for line in section.splitlines() if line.startswith("| `b`"))
    assert "+1.2 %" in row_a and "+5 %" in row_a
    assert "-0.04 %" in row_b and "open (inflow)" in row_b
    assert "conservation" not in scorecard.markdown(_card([("drop", "e", 0.1, "a", 0.1)]))
