"""What a newcomer to the Python API gave the search, the relaxed search, `reproduce` and
`solve_launch`, and what they now say: a .tb path for a model, strings for numbers, a string for a
list, workers=0, an unknown reference mode, a hysteresis model of another actuator.

Every refusal is a testbed error raised before any solve: the solvers are replaced by a stand-in
that fails the test if it is reached (`no_solve`).  One short search (t_f = 0.3 s, one phase,
not refined) checks that a reference given as a string is the sequence, not its letters."""

from __future__ import annotations

import math

import pytest

import testbed
from conftest import CONFIGS
from testbed.errors import RequestError, UnknownModeError
from testbed.optimal.launch import make_spec, solve_launch
from testbed.optimal.transcription import build_ocp
from testbed.sequences.relaxed import relaxed_sequence
from testbed.sequences.search import search
from testbed.studies.paper import reproduce


class Reached(Exception):
    """The stand-in for a solve (or, in `reproduce`, for compiling the model) was called."""


@pytest.fixture(scope="module")
def bsa_cal():
    return testbed.compile_file(CONFIGS / "bsa.tb", params="calibrated")


@pytest.fixture(scope="module")
def spec(bsa_cal):
    return make_spec(("SEA",), tf=0.3, model=bsa_cal)


@pytest.fixture
def no_solve(monkeypatch):
    """Every heavy step of the four entry points raises `Reached` instead of running."""
    def reached(*args, **kwargs):
        raise Reached

    for target in ("testbed.sequences.search._solve_one", "testbed.sequences.search.admissible_sequences",
                   "testbed.sequences.relaxed.problem_data", "testbed.sequences.relaxed.relaxed_problem",
                   "testbed.optimal.launch.optimize", "testbed.studies.paper.model_from_source",
                   "testbed.studies.paper.run_parallel"):
        monkeypatch.setattr(target, reached)


def refused(call, match, error=RequestError):
    """`call` raises `error` matching `match` (not a raw Python error, nor after a solve)."""
    with pytest.raises(error, match=match):
        call()


# --------------------------------------------------------------------------- 1. search
@pytest.mark.parametrize("kwargs, match", [
    (dict(model=str(CONFIGS / "bsa.tb"), tf=0.3), "search: model must be a compiled model"),
    (dict(max_phases="2"), "max_phases must be a whole number"),
    (dict(tf=0.3, max_phases=1, tolerance=-1), r"tolerance .* in \[0, 1\)"),
    (dict(tf=0.3, tolerance="0.01"), "tolerance"),
    (dict(tf=0.3, tolerance=float("nan")), "tolerance"),
    (dict(tf=0.3, workers=0), "workers must be a whole number >= 1, got 0"),
    (dict(tf=0.3, q0="x"), "q0 must be a finite angle in rad"),
    (dict(q0=math.radians(190)), "more than half a turn"),
    (dict(tf_max=0), "t_f max must be positive"),
    (dict(tf=0.3, progress="bar"), "progress must be a function"),
    (dict(tf=0.3, references=[("SEA", "SEA")]), "SEA twice in a row"),
    (dict(tf=0.3, references=[()]), "reference sequence is empty"),
    (dict(tf=0.3, references=5), "references must be mode sequences"),
    (dict(tf=0.3, references=[[1, 2]]), "mode names"),
], ids=["path", "max_phases-str", "tolerance-negative", "tolerance-str", "tolerance-nan", "workers-0",
        "q0-str", "q0-half-turn", "tf_max-0", "progress-str", "reference-repeat", "reference-empty",
        "references-int", "reference-ints"])
def test_search_refuses_its_arguments_before_solving(bsa_cal, no_solve, kwargs, match):
    kwargs = {"model": bsa_cal, **kwargs}
    refused(lambda: search(**kwargs), match)


@pytest.mark.parametrize("references", [[("XYZ",)], "XYZ", ["BRK,XYZ"], ("SAE",)], ids=["list", "str", "str-in-list",
                                                                                        "tuple"])
def test_a_reference_of_an_unknown_mode_is_refused(bsa_cal, no_solve, references):
    refused(lambda: search(bsa_cal, tf=0.3, references=references), "no mode named", UnknownModeError)


def test_search_takes_its_defaults_and_a_reference_string_to_the_solve(bsa_cal, no_solve):
    for refs in ((), "SEA", "BRK,SEA", ("BRK", "SEA"), [("BRK", "SEA"), "SEA"]):
        with pytest.raises(Reached):
            search(bsa_cal, tf=0.3, references=refs)


def test_a_reference_given_as_a_string_is_the_sequence_not_its_letters(bsa_cal):
    result = search(bsa_cal, tf=0.3, max_phases=1, refine=False, workers=1, references="SEA")
    assert set(result.references) == {"SEA"}
    assert result.references["SEA"] == pytest.approx(result.row(("SEA",)).objective)


# --------------------------------------------------------------------------- 2. relaxed_sequence
@pytest.mark.parametrize("kwargs, match", [
    (dict(model=str(CONFIGS / "bsa.tb")), "relaxed_sequence: model must be a compiled model"),
    (dict(q0="x"), "q0 must be a finite angle in rad, got 'x'"),
    (dict(q0=float("inf")), "q0 must be a finite angle"),
    (dict(q0=4.0), "more than half a turn"),
    (dict(rho="abc"), "rho must be the penalty weights"),
    (dict(rho=10.0), "rho must be the penalty weights"),
    (dict(rho=()), "rho must be the penalty weights"),
    (dict(rho=(0.0, -1.0)), "rho must be the penalty weights"),
    (dict(rho=(0.0, float("nan"))), "rho must be the penalty weights"),
    (dict(tau_c="1ms"), "tau_c must be a positive time"),
    (dict(tau_c=0.0), "tau_c must be a positive time"),
    (dict(substeps=2.5), "substeps"),
    (dict(max_phases="3"), "max_phases"),
    (dict(resolve="no"), "resolve must be True or False"),
], ids=["path", "q0-str", "q0-inf", "q0-half-turn", "rho-str", "rho-number", "rho-empty", "rho-negative",
        "rho-nan", "tau_c-str", "tau_c-0", "substeps-float", "max_phases-str", "resolve-str"])
def test_the_relaxed_search_refuses_its_arguments_before_solving(bsa_cal, no_solve, kwargs, match):
    kwargs = {"model": bsa_cal, "tf": 0.3, **kwargs}
    refused(lambda: relaxed_sequence(**kwargs), match)


def test_the_relaxed_search_takes_good_arguments_to_the_solve(bsa_cal, no_solve):
    import numpy as np

    for kwargs in ({}, {"rho": [0, 1, 10]}, {"rho": np.array([0.0, 5.0])}, {"q0": 0.5, "tf": None},
                   {"tau_c": 2e-3}):
        with pytest.raises(Reached):
            relaxed_sequence(bsa_cal, **{"tf": 0.3, **kwargs})


# --------------------------------------------------------------------------- 3. reproduce
@pytest.mark.parametrize("kwargs, match", [
    (dict(tf_values=[0.2], q0_deg="30"), "q0_deg must be a list of start angles in degrees"),
    (dict(tf_values=[0.2], q0_deg=["30"]), "every q0_deg value must be a finite angle in degrees, got '30'"),
    (dict(tf_values=[0.2], q0_deg=[]), "no q0_deg values"),
    (dict(tf_values=[0.2], q0_deg=[30, 30]), "'30' is given twice"),
    (dict(tf_values=[0.2], q0_deg=[200]), "200 deg is more than half a turn: the same start is -160 deg"),
    (dict(tf_values="1.0"), r"tf values must be a list of numbers, got '1\.0'"),
    (dict(tf_values=[]), "no tf values"),
    (dict(tf_values=[0.2, "0.3"]), "finite number"),
    (dict(tf_values=[0.2, 0.2]), "given twice"),
    (dict(tf_values=[0.2], workers=0), "workers must be a whole number >= 1, got 0"),
    (dict(tf_values=[0.2], workers=1.5), "workers"),
], ids=["q0-str", "q0-str-value", "q0-empty", "q0-twice", "q0-half-turn", "tf-str", "tf-empty", "tf-str-value",
        "tf-twice", "workers-0", "workers-float"])
def test_reproduce_refuses_its_arguments_before_compiling(no_solve, kwargs, match):
    refused(lambda: reproduce(**kwargs), match)


def test_reproduce_takes_good_arguments_on(no_solve):
    with pytest.raises(Reached):
        reproduce(tf_values=(0.2, 1.0), q0_deg=(10, 30.0), workers=1)
    with pytest.raises(Reached):
        reproduce()  # the defaults


# --------------------------------------------------------------------------- 4. solve_launch
def test_solve_launch_refuses_an_ocp_that_is_not_this_problems(bsa_cal, spec, no_solve):
    refused(lambda: solve_launch(bsa_cal, spec, ocp="x"), "ocp must be None or this problem's transcription")
    other = build_ocp(bsa_cal, make_spec(("BRK", "SEA"), tf=0.3, model=bsa_cal))
    refused(lambda: solve_launch(bsa_cal, spec, ocp=other), r"ocp transcribes .*BRK→SEA on its own grid")
    with pytest.raises(Reached):
        solve_launch(bsa_cal, spec, ocp=build_ocp(bsa_cal, spec))


@pytest.fixture(scope="module")
def bsa_hysteresis():
    return testbed.compile_file(CONFIGS / "bsa.tb", params="calibrated", hysteresis=True)


def test_the_hysteresis_model_must_be_this_configuration_with_hysteresis(bsa_cal, spec, bsa_hysteresis, no_solve):
    sea_h = testbed.compile_file(CONFIGS / "sea.tb", hysteresis=True)
    refused(lambda: solve_launch(bsa_cal, spec, replay=True, hysteresis_model=sea_h),
            r"sea\.tb .*is not this model's configuration.*hysteresis=True")
    refused(lambda: solve_launch(bsa_cal, spec, replay=True, hysteresis_model=bsa_cal),
            r"compiled without hysteresis.*compile_file\(.*bsa\.tb.*hysteresis=True\)")
    refused(lambda: solve_launch(bsa_cal, spec, replay=True, hysteresis_model=str(CONFIGS / "bsa.tb")),
            r"hysteresis_model must be the model's configuration compiled with hysteresis")
    refused(lambda: solve_launch(bsa_cal, spec, hysteresis_model=bsa_hysteresis), "pass replay=True")
    # the same configuration: compiled with hysteresis (another parameter set too: the replay maps
    # the solution's parameters onto it), the same text from another path, a saved copy
    paper_h = testbed.compile_file(CONFIGS / "bsa.tb", hysteresis=True)
    text_h = testbed.compile_text((CONFIGS / "bsa.tb").read_text(), params="calibrated", hysteresis=True)
    for good in (bsa_hysteresis, paper_h, text_h, testbed.load_model(bsa_hysteresis.saved_copy())):
        with pytest.raises(Reached):
            solve_launch(bsa_cal, spec, replay=True, hysteresis_model=good)


def test_reproduce_defaults_to_the_command_lines_parameter_set():
    """`reproduce()` had defaulted to the calibrated set and `testbed reproduce` to the paper's:
    one call, two answers."""
    import inspect

    from testbed.cli.main import build_parser

    args = build_parser().parse_args(["reproduce"])
    assert inspect.signature(reproduce).parameters["params"].default == args.params == "paper"


def test_replay_itself_checks_its_hysteresis_model(bsa_cal):
    """`replay` called directly had taken any hysteresis model (the check was solve_launch's)."""
    from testbed.optimal.simulate import replay

    sol = type("S", (), {})()  # never reached: the model is refused first
    with pytest.raises(RequestError, match="replay: hysteresis_model must be the model's configuration"):
        replay(bsa_cal, sol, hysteresis_model="bsa.tb")
