"""Mode-sequence search: enumeration with pruning and ranking, and the relaxed method."""

import pytest

from testbed.optimal.launch import make_spec, solve_launch

from testbed.sequences.search import Ranked, admissible_sequences, rank, search
from testbed.sequences.relaxed import relaxed_sequence, segmentations

from conftest import CONFIGS, compiled


def test_admissible_sequences_prune_with_reasons():
    model = compiled("M-S-B-C-L").model
    cands = admissible_sequences(model, 3)
    seqs = [c.sequence for c in cands]
    assert len(seqs) == 4 + 4 * 3 + 4 * 3 * 3  # no mode twice in a row
    assert all(a != b for s in seqs for a, b in zip(s, s[1:]))
    reasons = {c.sequence: c.pruned for c in cands}
    assert "held in the last mode BRK" in reasons[("SEA", "BRK")]
    assert "no mode couples the motor to the link" in reasons[("STG", "DEC")]
    assert reasons[("BRK", "SEA")] is None and reasons[("STG", "SEA")] is None
    # with the link raised, gravity can move a decoupled link: not pruned
    assert {c.sequence: c.pruned for c in admissible_sequences(model, 2, q0=0.5)}[("STG", "DEC")] is None


def test_rank_reports_ties_and_prefers_shorter():
    rows = [Ranked(("A", "B"), 5.0, [], "ok", 0), Ranked(("B",), 5.0 + 1e-4, [], "ok", 0),
            Ranked(("C",), 4.0, [], "ok", 0), Ranked(("D",), None, [], "failed", 0)]
    ranked = rank(rows, tolerance=1e-3)
    assert [r.sequence for r in ranked] == [("B",), ("A", "B"), ("C",), ("D",)]
    assert ranked[0].rank == ranked[1].rank == 1 and ranked[0].tie_with == ("A→B",)
    assert ranked[2].rank == 2 and ranked[2].tie_with is None and ranked[3].rank == 3


def test_segmentation_finds_the_closest_k_phase_rounding():
    import numpy as np

    model = compiled("M-S-B-C-L").model
    modes = model.mode_names  # DEC SEA STG BRK
    W = np.zeros((10, 4))
    W[:3, 3] = 1  # BRK
    W[3:4, 2] = 1  # a blip of STG
    W[4:, 1] = 1  # SEA
    segs = {len(s[0]): s for s in segmentations(W, modes, 0.1, 3, model)}
    assert segs[2][0] == ("BRK", "SEA") and segs[2][2] == pytest.approx(1.0)  # the STG blip is the only error
    assert segs[3][0] == ("BRK", "STG", "SEA") and segs[3][2] == pytest.approx(0.0)
    assert segs[1][0] == ("SEA",)  # a last phase that holds the link is never chosen


@pytest.mark.slow
@pytest.mark.ci
def test_search_finds_at_least_brk_sea_on_the_bsa():
    model = compiled("M-S-B-C-L", "calibrated").model
    result = search(model, tf=1.0, max_phases=2, references=[("BRK", "SEA"), ("SEA",)])
    brk_sea, sea = result.row(("BRK", "SEA")), result.row(("SEA",))
    assert brk_sea.status == "Solve_Succeeded" and sea.status == "Solve_Succeeded"
    # "at least BRK->SEA": the best is no worse than an independent single solve of BRK->SEA
    solo = solve_launch(model, make_spec(("BRK", "SEA"), tf=1.0), check=False)
    best_value = max(r.objective for r in result.rows if r.objective is not None)  # ties list the shorter first
    assert best_value >= solo.objective * (1 - 1e-3)
    assert brk_sea.objective >= sea.objective - 1e-3 * sea.objective  # the embedding floor holds
    assert result.best.rank == 1 and len(result.pruned) == 10
    assert "BRK→SEA" in result.comparison(("BRK", "SEA"))
    # one answer per problem: the row the ranking names best is refined, and it is what a solve
    # of that sequence gives (SEA, the shortest of the tie: it was the search grid's 5.8786
    # beside BRK->SEA's refined 5.8882; refined 5.8874)
    assert result.best.refined
    again = solve_launch(model, make_spec(result.best.sequence, tf=1.0, model=model), check=False)
    assert result.best.objective == pytest.approx(again.objective, rel=1e-3)
    # BRK and STG are twins from rest: one problem, solved once (STG first in the model's order),
    # the BRK row its trajectory with BRK in the first phase
    stg_sea = result.row(("STG", "SEA"))
    assert stg_sea.objective == brk_sea.objective and stg_sea.durations == brk_sea.durations


def test_the_table_marks_the_values_of_the_search_grid():
    from testbed.sequences.search import Ranked, SearchResult, format_table

    rows = [Ranked(("SEA",), 5.8874, [1.0], "Solve_Succeeded", 1.0, rank=1, refined=True),
            Ranked(("SEA", "DEC"), 5.8786, [1.0, 0.0], "Solve_Succeeded", 1.0, rank=1)]
    lines = format_table(SearchResult("t_f = 1 s", rows, [], 2.0)).splitlines()
    assert "5.8874 " in lines[3] and "5.8786*" in lines[4]
    assert lines[-1].startswith("  * the search grid's value")
    plain = format_table(SearchResult("t_f = 1 s", rows[1:], [], 1.0))  # nothing refined: no marks
    assert "*" not in plain
    # the comparison lines mark a search grid's value the same way
    assert "vs SEA→DEC 5.879*:" in SearchResult("t_f = 1 s", rows, [], 2.0).comparison(("SEA", "DEC"))
    assert "*" not in SearchResult("t_f = 1 s", rows[1:], [], 1.0).comparison(("SEA", "DEC"))


@pytest.mark.slow
def test_relaxed_method_is_within_two_percent_of_enumeration():
    model = compiled("M-S-B-C-L", "calibrated").model
    enum = search(model, tf=1.0, max_phases=2)
    relaxed = relaxed_sequence(model, tf=1.0, max_phases=2)
    assert relaxed.exact is not None and relaxed.exact.success
    assert relaxed.objective >= 0.98 * enum.best.objective


@pytest.mark.slow
@pytest.mark.ci
def test_search_finds_at_least_stg_sea_for_the_raised_link():
    import math

    model = compiled("M-S-B-C-L", "calibrated").model
    result = search(model, q0=math.radians(30), tf_max=0.5, max_phases=2)
    stg_sea, sea = result.row(("STG", "SEA")), result.row(("SEA",))
    assert stg_sea.objective >= sea.objective - 1e-6
    solo = solve_launch(model, make_spec(("STG", "SEA"), tf_max=0.5, q0=math.radians(30)), check=False)
    best_value = max(r.objective for r in result.rows if r.objective is not None)
    assert best_value >= solo.objective * (1 - 1e-3)
    # sequences ending in a decoupled mode are not pruned here: gravity moves a free link
    assert result.row(("DEC",)) is not None and result.row(("DEC",)).objective > 0


def test_a_leader_whose_leading_phase_collapsed_is_ranked_with_its_suffix_refined():
    """The clutched SEA at t_f = 0.3 s: DEC->SEA (DEC collapsed) refined to 2.8086 was named the best,
    "+6.6 % vs SEA 2.634*" -- SEA's value of the search grid, which the torque-source motor needs
    refined (README); the same trajectory refined ties, and the shorter sequence is named."""
    from testbed.compiler import compile_file

    model = compile_file(CONFIGS / "clutched_sea.tb", params="calibrated")
    result = search(model, tf=0.3, max_phases=2, workers=1)
    sea, dec_sea = result.row(("SEA",)), result.row(("DEC", "SEA"))
    assert dec_sea.collapsed and sea.refined and dec_sea.refined
    assert result.best.sequence == ("SEA",) and sea.rank == dec_sea.rank
    assert sea.objective == pytest.approx(dec_sea.objective, rel=2e-3)
