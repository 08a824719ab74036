"""Options a command would have ignored or mixed up, refused with why (exit 2): `search --tf-max`
with a fixed t_f, `compile --json --latex` (both on standard output); and a search's summary
where the best ties with the row it is compared with."""

from __future__ import annotations

import json

import pytest

from conftest import CONFIGS
from testbed.cli.main import main
from testbed.sequences.search import Ranked, SearchResult, rank


@pytest.mark.parametrize("argv, said", [
    (["--tf", "0.3", "--tf-max", "0.1"], "this one fixes t_f (0.3 s): give --q0 ANGLE"),
    (["--tf-max", "0.4"], "this one fixes t_f (1 s)"),
    (["--q0", "30deg", "--tf", "0.4", "--tf-max", "0.4"], "with a fixed t_f (--tf 0.4) give one or the other"),
])
def test_search_refuses_a_tf_max_it_would_ignore(argv, said, capsys, monkeypatch):
    """`search --tf 0.3 --tf-max 0.1` had run with exit 0 and the bound ignored (solve refuses
    --tf with --tf-max)."""
    import testbed.sequences.search as search

    def no_search(*a, **k):
        raise AssertionError("the search ran")

    monkeypatch.setattr(search, "search", no_search)
    assert main(["search", str(CONFIGS / "sea.tb"), *argv]) == 2
    err = capsys.readouterr().err
    assert "--tf-max bounds the free final time of a --q0 search" in err and said in err


def test_compile_refuses_json_with_latex(capsys):
    """Both had been printed one after the other on standard output, so `json.loads` failed."""
    assert main(["compile", str(CONFIGS / "bsa.tb"), "--json", "--latex"]) == 2
    out = capsys.readouterr()
    assert out.out == "" and "give --json or --latex, not both" in out.err
    assert main(["compile", str(CONFIGS / "bsa.tb"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["motor_source"] == "velocity"


def test_a_best_that_ties_with_its_runner_up_says_tie_not_a_loss():
    """"best SEA 2.744 rad/s vs runner-up B→SEA 2.746: -0.002 rad/s" had read as a wrong ranking:
    within the tolerance the shorter sequence ranks first."""
    rows = rank([Ranked(("SEA",), 2.7443, [1.0], "Solve_Succeeded", 1.0, refined=True),
                 Ranked(("B", "SEA"), 2.7461, [0.037, 0.963], "Solve_Succeeded", 1.0, refined=True),
                 Ranked(("DEC", "SEA"), 2.5, [0.1, 0.9], "Solve_Succeeded", 1.0)], 2e-3)
    result = SearchResult("t_f = 1 s", rows, [], 1.0)
    assert result.best.sequence == ("SEA",)
    tie = result.comparison(("B", "SEA"))
    assert tie.startswith("best SEA 2.744 rad/s ties with B→SEA 2.746 (-0.002 rad/s")
    assert "shorter sequence ranks first" in tie
    assert result.comparison(("DEC", "SEA")) == "best SEA 2.744 rad/s vs DEC→SEA 2.500*: +0.244 rad/s (+9.8 %)"


def test_throw_takes_a_library_as_every_command_that_compiles(capsys, monkeypatch):
    """`throw` had no --library: an arm with a user's module type could not be thrown."""
    import testbed.model_cache as cache

    seen = {}

    def compiled(path, params=None, libraries=()):
        seen.update(path=path, libraries=libraries)
        raise KeyboardInterrupt  # what it was given is all this test asks

    monkeypatch.setattr(cache, "compile_cached", compiled)
    lib = str(CONFIGS.parent / "examples" / "damper_library.yaml")
    assert main(["throw", str(CONFIGS / "arm2_bsa.tb"), "--sequence", "shoulder=SEA", "elbow=SEA",
                 "--library", lib]) == 130
    assert seen["libraries"] == (lib,)
    assert main(["throw", "--experiment", "--library", lib]) == 2  # the shipped arms: nothing to lay it over
    assert "does not use --library" in capsys.readouterr().err


def test_a_negative_angle_with_its_unit_is_read_as_a_value(monkeypatch):
    """`--q0 -30deg` had been argparse's bare "expected one argument" (it reads a token that starts
    with '-' and is not a plain number as an option); `--q0=-30deg` had been the only way."""
    import testbed.optimal.launch as launch

    seen = {}

    def solved(model, spec, **kw):
        seen.update(q0=spec.q0, direction=spec.objective_direction)
        raise KeyboardInterrupt

    monkeypatch.setattr(launch, "solve_launch", solved)
    assert main(["solve", str(CONFIGS / "bsa.tb"), "--sequence", "SEA", "--q0", "-30deg"]) == 130
    assert seen["q0"] == pytest.approx(-0.5235987755982988) and seen["direction"] == 1


@pytest.mark.parametrize("argv, same", [(["--q0", "190deg"], "-170 deg"), (["--q0", "1000deg"], "-80 deg")])
def test_an_angle_past_half_a_turn_is_refused_with_the_same_start(argv, same, capsys):
    """190 deg had been solved with the direction -sign(q0) = -1, against gravity, where -170 deg
    (the same start) falls the other way: 4.63 against 5.05 rad/s for one physical problem."""
    assert main(["solve", str(CONFIGS / "bsa.tb"), "--sequence", "SEA", *argv]) == 2
    err = capsys.readouterr().err
    assert "is more than half a turn: the same start is " + same in err


def test_the_apis_q0_in_radians_is_checked_before_a_sweep():
    """certified_sweep(..., "q0", [10, 20]) had solved at 10 and 20 rad (degrees meant)."""
    import testbed
    from testbed.errors import RequestError
    from testbed.studies.sweep import certified_sweep

    model = testbed.compile_file(CONFIGS / "bsa.tb", params="calibrated")
    with pytest.raises(RequestError, match=r"q0 = 10 rad \(573 deg\).*q0 is in rad here: 10 deg is 0.1745 rad"):
        certified_sweep(model, "STG,SEA", "q0", [10, 20], tf_max=0.4)


def test_a_horizon_shorter_than_a_collapsed_phase_is_refused(capsys):
    """--tf 0.0005 had been solved and said "(BRK, SEA collapsed: same as SEA)", its one launch
    phase collapsed too, with a CSV of one row at t = 0."""
    from testbed.optimal.problem import MIN_HORIZON
    from testbed.optimal.transcription import COLLAPSED

    assert MIN_HORIZON == COLLAPSED
    assert main(["solve", str(CONFIGS / "bsa.tb"), "--sequence", "BRK,SEA", "--tf", "0.0005"]) == 2
    assert "is shorter than a phase is told apart from a collapsed one (1 ms)" in capsys.readouterr().err


def test_the_relaxed_search_says_when_its_best_has_a_collapsed_phase(capsys):
    """It had named STG→BRK→SEA (durations 0.191, 0.000, 0.109) the best without a word that BRK
    collapsed, so the launch is STG→SEA's."""
    assert main(["search", str(CONFIGS / "bsa.tb"), "--method", "relaxed", "--tf", "0.3", "--params",
                 "calibrated"]) == 0
    best = capsys.readouterr().out.strip().splitlines()[-1]
    assert best.startswith("best ")
    label = best.split(" rad/s")[0]
    durations = [float(d) for d in best.split("phase durations ")[1].split(" s,")[0].split(", ")]
    assert ("collapsed: same as" in label) == any(d < 1e-3 for d in durations)


@pytest.mark.parametrize("argv, said", [
    (["throw", str(CONFIGS / "arm2_bsa.tb"), "--search", "--tf", "0.3", "--modes", "SEA,SEX"],
     "--modes: no joint has a mode 'SEX' (did you mean 'SEA'?)"),
    (["throw", str(CONFIGS / "arm2_bsa.tb"), "--search", "--tf", "0.3", "--modes", "SEA,SEA"],
     "--modes: SEA is given twice"),
    (["throw", str(CONFIGS / "arm2_bsa.tb"), "--sequence", "shoulder=SEA", "elbow=SEA", "--max-phases", "2"],
     "does not use --max-phases"),
    (["explore", str(CONFIGS.parent / "examples" / "stiffness_study.yaml"), "--scheduler", "tcp://127.0.0.1:1",
      "--workers", "2"], "explore --workers sizes the local process pool"),
])
def test_options_an_arm_or_a_study_would_ignore_are_refused(argv, said, capsys, monkeypatch):
    """'--modes SEA,SEX' had searched SEA alone, '--max-phases 2' without --search and
    'explore --scheduler ... --workers 2' had been accepted and ignored, all with exit 0."""
    import testbed.studies.explore as explore

    def never(*a, **k):
        raise AssertionError("it ran")

    monkeypatch.setattr(explore, "run_study", never)  # the search's refusal comes before its first solve
    assert main(argv) == 2
    assert said in capsys.readouterr().err
