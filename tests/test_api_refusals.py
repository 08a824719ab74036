"""The Python API refuses what it cannot do, with testbed's own errors: a parameter set the model
was not compiled with, overrides that had been dropped, an unknown sweep kind, times outside a
solution, parameter vectors out of range, strings read letter by letter, wrong argument types.

Every check raises before a solve; the few solves here are short (t_f = 0.3 s, two starts, not
refined)."""

from __future__ import annotations

import numpy as np
import pytest

import testbed
from conftest import CONFIGS, ROOT
from testbed.errors import InvalidValueError, LibraryError, RequestError, UnknownModeError
from testbed.optimal.launch import make_spec, solve_launch
from testbed.optimal.problem import Collocation, OcpSpec, params_vector
from testbed.studies.paper import reproduce
from testbed.studies.sweep import certified_sweep, model_from_source, sweep, sweep_with_baseline


@pytest.fixture(scope="module")
def bsa_paper():
    return testbed.compile_file(CONFIGS / "bsa.tb")


@pytest.fixture(scope="module")
def bsa_cal():
    return testbed.compile_file(CONFIGS / "bsa.tb", params="calibrated")


@pytest.fixture(scope="module")
def sea_solution(bsa_cal):
    spec = make_spec(("SEA",), tf=0.3, model=bsa_cal)
    return solve_launch(bsa_cal, spec, n_starts=2, refine=False, check=False)


@pytest.fixture(scope="module")
def arm():
    return testbed.compile_file(CONFIGS / "arm2_bsa.tb", params="calibrated")


# --------------------------------------------------------------------------- 1. parameter sets
def test_a_compiled_model_is_not_relabelled_with_another_set(bsa_paper):
    with pytest.raises(RequestError, match="compiled with set 'paper'.*pass the .tb path to use 'calibrated'"):
        sweep_with_baseline(bsa_paper, "calibrated", ("SEA",), "tf", [0.3], workers=1)
    with pytest.raises(RequestError, match="compiled with set 'paper'"):
        reproduce("calibrated", source=bsa_paper, workers=1)


def test_a_compiled_model_with_its_own_set_is_used_as_it_is(bsa_cal, tmp_path):
    assert model_from_source(bsa_cal, "calibrated") is bsa_cal
    assert model_from_source(bsa_cal, None) is bsa_cal
    bsa_cal.save(tmp_path / "saved")
    with pytest.raises(RequestError, match="compiled with set 'calibrated'"):
        model_from_source(str(tmp_path / "saved"), "paper")
    with pytest.raises(RequestError, match="overrides by name go to sweep_with_baseline"):
        model_from_source(bsa_cal, {"S.K": 25.0})


def test_overrides_of_a_sweep_reach_the_optimizer(bsa_cal):
    own = sweep(bsa_cal, ("SEA",), "tf", [0.3], n_starts=2).objectives[0]
    stiff = sweep(bsa_cal, ("SEA",), "tf", [0.3], params={"S.K": 25.0}, n_starts=2).objectives[0]
    assert abs(stiff - own) > 1e-3  # the override changes the optimum
    res = sweep_with_baseline(bsa_cal, {"S.K": 25.0}, ("SEA",), "tf", [0.3], workers=1)
    assert res[0].objectives[0] == pytest.approx(sweep(bsa_cal, ("SEA",), "tf", [0.3],
                                                       params={"S.K": 25.0}).objectives[0], rel=1e-9)
    with pytest.raises(InvalidValueError, match="S.K"):
        sweep_with_baseline(bsa_cal, {"S.K": -25.0}, ("SEA",), "tf", [0.3], workers=1)


# --------------------------------------------------------------------------- 2. sweep requests
@pytest.mark.parametrize("kind", ["t_f", "TF", "q_0"])
def test_an_unknown_sweep_kind_is_refused_everywhere(bsa_cal, kind):
    with pytest.raises(RequestError, match="unknown sweep kind"):
        certified_sweep(bsa_cal, [("SEA",)], kind, [0.4], workers=1)
    with pytest.raises(RequestError, match="unknown sweep kind"):
        sweep_with_baseline(bsa_cal, None, ("SEA",), kind, [0.4], workers=1, refine=True)
    with pytest.raises(RequestError, match="unknown sweep kind"):
        sweep(bsa_cal, ("SEA",), kind, [0.4])


def test_empty_and_repeated_sweep_values_are_refused(bsa_cal):
    with pytest.raises(RequestError, match="no tf values"):
        sweep(bsa_cal, ("SEA",), "tf", [])
    with pytest.raises(RequestError, match="no q0 values"):
        certified_sweep(bsa_cal, [("SEA",)], "q0", [], workers=1)
    with pytest.raises(RequestError, match="'0.3' is given twice.*give each point once"):
        sweep(bsa_cal, ("SEA",), "tf", [0.3, 0.3])
    with pytest.raises(RequestError, match="given twice"):
        certified_sweep(bsa_cal, [("SEA",)], "tf", [0.3, 0.5, 0.3], workers=1)
    with pytest.raises(RequestError, match="given twice"):
        sweep_with_baseline(bsa_cal, None, ("SEA",), "q0", [0.5, 0.5], workers=1)
    with pytest.raises(RequestError, match="t_f"):
        certified_sweep(bsa_cal, [("SEA",)], "tf", [0.5, -0.1], workers=1)  # before the 0.5 s point
    with pytest.raises(RequestError, match="finite number"):
        sweep(bsa_cal, ("SEA",), "q0", [float("nan")])


# --------------------------------------------------------------------------- 3. Solution.sample
def test_a_solution_is_sampled_only_within_its_time_span(sea_solution):
    sol = sea_solution
    for t in (5.0, -0.1, [0.1, sol.tf + 1e-3]):
        with pytest.raises(RequestError, match="outside the solution's time span"):
            sol.sample(t)
    with pytest.raises(RequestError, match="NaN"):
        sol.sample(float("nan"))
    with pytest.raises(RequestError, match="a time in s"):
        sol.sample("0.1")
    with pytest.raises(RequestError, match="1-D"):
        sol.sample(np.zeros((2, 2)))
    # within the tolerance a time is t_f itself (the durations sum to t_f within Ipopt's tolerance)
    X_end, U_end, P_end = sol.sample(sol.tf)
    X, U, P = sol.sample(sol.tf + 1e-12)
    assert np.array_equal(X, X_end) and np.array_equal(U, U_end) and np.array_equal(P, P_end)
    X, _, _ = sol.sample(np.linspace(0.0, sol.tf, 7))
    assert X.shape == (7, len(sol.phases[0].x[0]))


def test_the_writers_still_sample_up_to_t_f(bsa_cal, sea_solution):
    from testbed.report.writers import trajectory_table

    cols = trajectory_table(bsa_cal, sea_solution)
    assert cols["t"][-1] == pytest.approx(sea_solution.tf, abs=1e-9)


# --------------------------------------------------------------------------- 4. parameter vectors
def test_a_parameter_vector_is_checked_as_overrides_are(bsa_cal):
    spec = make_spec(("SEA",), tf=0.3, model=bsa_cal)
    p = bsa_cal.p0()
    p[bsa_cal.param_index("S.K")] *= -1
    with pytest.raises(InvalidValueError, match=r"S\.K = -\d+.*must be > 0"):
        solve_launch(bsa_cal, spec, params=p)
    with pytest.raises(InvalidValueError, match="must be finite"):
        solve_launch(bsa_cal, spec, params=np.full(bsa_cal.n_params, np.nan))
    with pytest.raises(RequestError, match="3 entries"):
        params_vector(bsa_cal, np.ones(3))
    with pytest.raises(RequestError, match="chosen when compiling"):
        solve_launch(bsa_cal, spec, params="calibrated")
    assert np.array_equal(params_vector(bsa_cal, bsa_cal.p0()), bsa_cal.p0())


def test_overrides_that_leave_a_body_without_inertia_are_refused(bsa_cal, tmp_path):
    """L.L = 0 by name had been solved as given: Ipopt met NaNs in every evaluation (a study's row
    said Invalid_Number_Detected, exit 0).  The compiler refuses the same value in a set as a
    massless free body; an override, a vector and a study's grid now say so too, before a solve.
    A part may be 0 where its body keeps inertia, and the velocity-source motor's body may be
    massless (its velocity is the command)."""
    from testbed.studies.explore import load_study

    spec = make_spec(("SEA",), tf=0.3, model=bsa_cal)
    with pytest.raises(InvalidValueError, match=r"L\.L = 0 kg\*m\^2 leaves body J_l \(L\.L\) without inertia"):
        solve_launch(bsa_cal, spec, params={"L.L": 0.0})
    p = bsa_cal.p0()
    p[bsa_cal.param_index("L.L")] = 0.0
    with pytest.raises(InvalidValueError, match=r"parameter vector: L\.L = 0 .*massless free body"):
        params_vector(bsa_cal, p)
    body_s = {n: 0.0 for n in ("S.S_o", "S.T_i", "S.T_o", "B.B", "C.C_i")}
    with pytest.raises(InvalidValueError, match="body J_s"):
        bsa_cal.p0(**body_s)
    bsa_cal.p0(**{**body_s, "C.C_i": 1e-4})  # one part left: the body keeps inertia
    bsa_cal.p0(**{"M.M": 0.0, "S.S_i": 0.0})  # the velocity source's body
    torque = testbed.compile_file(CONFIGS / "clutched_sea.tb")
    with pytest.raises(InvalidValueError, match=r"motor body, which the torque-source motor cannot drive"):
        torque.p0(**{"M.M": 0.0, "C.C_i": 0.0})
    study = tmp_path / "zero.yaml"
    study.write_text(f"name: zero\nparams: calibrated\nconfigs:\n  BSA: {CONFIGS / 'bsa.tb'}\n"
                     "parameters:\n  L.L: [0, 0.05]\nexperiments:\n  - tf: [0.5]\nsequences:\n  BSA: [[SEA]]\n")
    with pytest.raises(InvalidValueError, match=r"zero\.yaml: parameters\.L\.L: config BSA: L\.L = 0 .*without inertia"):
        load_study(study)


# --------------------------------------------------------------------------- 5. strings for lists
def test_one_library_path_is_a_one_element_list():
    with pytest.raises(LibraryError, match="nowhere/lib.yaml"):
        testbed.compile_file(CONFIGS / "bsa.tb", libraries="/nowhere/lib.yaml")
    lib = ROOT / "examples" / "damper_library.yaml"
    one = testbed.compile_file(CONFIGS / "bsa.tb", libraries=str(lib))
    assert one.param_names == testbed.compile_file(CONFIGS / "bsa.tb", libraries=[lib]).param_names


def test_a_joint_sequence_may_be_a_string(arm):
    from testbed.optimal.throw import parse_sequences

    want = {"shoulder": ("BRK", "SEA"), "elbow": ("SEA",)}
    assert parse_sequences(arm, {"shoulder": ("BRK", "SEA"), "elbow": "SEA"}) == want
    assert parse_sequences(arm, {"shoulder": "BRK,SEA", "elbow": "SEA"}) == want
    with pytest.raises(UnknownModeError, match="joint elbow has no mode 'SAE'"):
        parse_sequences(arm, {"shoulder": "BRK,SEA", "elbow": "SAE"})


def test_a_single_sequence_of_a_certified_sweep(bsa_cal):
    from testbed.studies.sweep import sequences_arg

    assert sequences_arg(("SEA",)) == [("SEA",)]
    assert sequences_arg("BRK,SEA") == [("BRK", "SEA")]
    assert sequences_arg([("BRK", "SEA"), "SEA"]) == [("BRK", "SEA"), ("SEA",)]
    with pytest.raises(UnknownModeError, match="'XYZ'"):  # the sequence's modes, not its letters
        certified_sweep(bsa_cal, ("SEA", "XYZ"), "tf", [0.3], workers=1)


# --------------------------------------------------------------------------- 6. wrong arguments
@pytest.mark.parametrize("call", [
    lambda: testbed.compile_file(None),
    lambda: testbed.compile_file(CONFIGS / "bsa.tb", params={"S.K": 20}),
    lambda: testbed.compile_text(None),
    lambda: testbed.compile_text(123),
    lambda: testbed.compile_text("M-S-L\nL: Link(a = rigid)", libraries=[3]),
], ids=["file-None", "params-dict", "text-None", "text-int", "libraries-int"])
def test_the_compiler_refuses_wrong_arguments(call):
    with pytest.raises(RequestError):
        call()


def test_the_params_dict_of_the_compiler_says_where_overrides_go():
    with pytest.raises(RequestError, match=r"overrides by name go to .*p0"):
        testbed.compile_file(CONFIGS / "bsa.tb", params={"S.K": 20})


@pytest.mark.parametrize("call, match", [
    (lambda: Collocation("radau", "3", 10), "degree"),
    (lambda: Collocation("radau", 3, 10.5), "intervals"),
    (lambda: Collocation("radau", 3, True), "intervals"),
    (lambda: OcpSpec(("SEA",), tf=0.3, ipopt={"bogus_opt": 1}), "bogus_opt"),
    (lambda: OcpSpec(("SEA",), tf=0.3, ipopt={"max_iter": "many"}), "wrong type"),
    (lambda: OcpSpec(("SEA",), tf=0.3, x0=("a", "b")), "x0"),
    (lambda: make_spec(None, tf=0.3), "mode names"),
    (lambda: make_spec([1, 2], tf=0.3), "mode names"),
    (lambda: make_spec(("SEA",), tf=True), "number of seconds"),
    (lambda: make_spec(("SEA",), tf=0.3, direction=True), r"direction must be \+1 or -1"),
], ids=["degree-str", "intervals-float", "intervals-bool", "ipopt-name", "ipopt-type", "x0-str",
        "seq-None", "seq-ints", "tf-bool", "direction-bool"])
def test_problem_statements_refuse_wrong_arguments(call, match):
    with pytest.raises(RequestError, match=match):
        call()


def test_solve_launch_refuses_before_solving(bsa_cal):
    spec = make_spec(("SEA",), tf=0.3, model=bsa_cal)
    with pytest.raises(RequestError, match="n_starts"):
        solve_launch(bsa_cal, spec, n_starts="3")
    with pytest.raises(RequestError, match=r"x0 has 2 entries; the model's state has 5"):
        solve_launch(bsa_cal, OcpSpec(("SEA",), tf=0.3, x0=(1.0, 2.0)))
    with pytest.raises(RequestError, match="compiled model"):
        solve_launch(str(CONFIGS / "bsa.tb"), spec)
    with pytest.raises(RequestError, match="OcpSpec"):
        solve_launch(bsa_cal, ("SEA",))


def test_the_relaxed_search_refuses_its_grid_and_horizon(bsa_cal):
    from testbed.sequences.relaxed import relaxed_sequence

    with pytest.raises(RequestError, match="intervals"):
        relaxed_sequence(bsa_cal, tf=0.3, intervals=0)
    with pytest.raises(RequestError, match="t_f max must be positive"):
        relaxed_sequence(bsa_cal, tf_max=0, q0=0.5)
    with pytest.raises(RequestError, match="longer than a launch problem"):
        relaxed_sequence(bsa_cal, tf_max=11.0, q0=0.5)


def test_a_throw_names_the_joint_it_does_not_know(arm):
    from testbed.optimal.throw import ThrowSpec, solve_throw

    with pytest.raises(RequestError, match="intervals"):
        ThrowSpec((("shoulder", ("SEA",)), ("elbow", ("SEA",))), tf=0.3, intervals=0)
    with pytest.raises(RequestError, match="no joint named 'wrist'"):
        solve_throw(arm, ThrowSpec((("wrist", ("SEA",)),), tf=0.3, intervals=6), n_starts=1, refine=False)
    with pytest.raises(RequestError, match="arm's order"):
        solve_throw(arm, ThrowSpec((("elbow", ("SEA",)), ("shoulder", ("SEA",))), tf=0.3, intervals=6),
                    n_starts=1, refine=False)
    spec = ThrowSpec((("shoulder", "BRK,SEA"), ("elbow", "SEA")), tf=0.3, intervals=6)
    assert spec.sequences == (("shoulder", ("BRK", "SEA")), ("elbow", ("SEA",)))

