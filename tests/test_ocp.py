"""The optimal-control stage: statement, transcription, known answers,
consistency rules, failures reported as failures."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from conftest import CONFIGS, study_file
from testbed.errors import RequestError, SolverError, UnknownModeError
from testbed.studies.paper import consistency
from testbed.optimal.launch import make_spec
from testbed.studies.sweep import sweep
from testbed.optimal.globalize import embed, optimize, prepend_rest
from testbed.optimal.ocp import Collocation, OcpSpec, build_ocp, initial_state


@pytest.fixture(scope="module")
def bsa_cal():
    from testbed import compile_file

    return compile_file(CONFIGS / "bsa.tb", params="calibrated")


@pytest.fixture(scope="module")
def sea_cal():
    from testbed import compile_file

    return compile_file(CONFIGS / "sea.tb", params="calibrated")


def _linear(model):
    """Frictionless, gravity-free, bounds out of the way: a linear system."""
    over = {k: 0.0 for k in model.param_names if k.endswith(".tau_C") or k.endswith(".d")}
    over.update({"model.g": 0.0, "S.phi_max": 100.0, "S.tau_max": 1e4, "M.theta_max": 100.0})
    return model.p0(**over)


# --- statement ---------------------------------------------------------------------


@pytest.mark.parametrize("kw, match", [
    ({"tf": 0.0}, "positive"),
    ({"tf": -1.0}, "positive"),
    ({"tf": 1.0, "tf_max": 0.5}, "exactly one"),
    ({}, "exactly one"),
    ({"tf_max": 0.5, "tf_min": 0.6}, "tf_min"),
    ({"tf": 1.0, "direction": 2}, "direction"),
])
def test_spec_rejects_impossible_requests(kw, match):
    with pytest.raises(RequestError, match=match):
        OcpSpec(("SEA",), **kw)


def test_unknown_mode_suggests(bsa_cal):
    with pytest.raises(UnknownModeError, match="did you mean 'SEA'"):
        build_ocp(bsa_cal, OcpSpec(("BRK", "SAE"), tf=1.0))


def test_initial_state_rule(bsa_cal, sea_cal):
    """Springs start unloaded: M-S-L's motor starts at q0, the BSA's at 0."""
    q0 = math.radians(30)
    assert initial_state(bsa_cal, q0).tolist() == [0, 0, q0, 0, 0]
    assert initial_state(sea_cal, q0).tolist() == [q0, q0, 0]


def test_bound_that_cannot_hold_is_a_request_error(sea_cal):
    # the SEA's motor starts at q0 = 50 deg, beyond theta_max = 0.5 rad
    ocp = build_ocp(sea_cal, OcpSpec(("SEA",), tf_max=0.5, collocation=Collocation(intervals=10)))
    spec = dataclasses.replace(ocp.spec, q0=math.radians(50))
    with pytest.raises(RequestError, match="theta"):
        ocp.solve(sea_cal.p0(**{"M.theta_max": 0.5}), spec=spec)
    from testbed.errors import InvalidValueError

    with pytest.raises(InvalidValueError, match="M.u_max = -1 rad/s: must be > 0 rad/s"):
        sea_cal.p0(**{"M.u_max": -1.0})  # an override by name is checked as a parameter set is
    pv = sea_cal.p0()
    pv[sea_cal.param_index("M.u_max")] = -1.0  # a raw vector: the bounds' own check
    with pytest.raises(RequestError, match="negative"):
        ocp.solve(pv)


def test_ipopt_failure_is_reported_with_status(sea_cal):
    """A floor above every reachable speed: Ipopt fails, we say so."""
    ocp = build_ocp(sea_cal, OcpSpec(("SEA",), tf=0.2, collocation=Collocation(intervals=10)))
    with pytest.raises(SolverError) as info:
        ocp.solve(floor=100.0)
    assert info.value.status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert info.value.status in str(info.value)
    sol = ocp.solve(floor=100.0, raise_on_failure=False)
    assert not sol.success


# --- known answers -------------------------------------------------------------------


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
@pytest.mark.parametrize("half_periods", [1.0, 1.5])
def test_linear_sea_reaches_the_analytic_optimum(sea_cal, scheme, half_periods):
    """Frictionless, gravity-free M-S-L with inactive state bounds: q̇(T) is
    the convolution of u with ω sin(ωt), so the optimum is bang-bang with
    q̇(T) = u_max ∫_0^{ωT} |sin x| dx (= 2 u_max per half period)."""
    p = _linear(sea_cal)
    J = sum(sea_cal.p0()[sea_cal.param_index(n)] for n in ("S.S_o", "S.T_i", "S.T_o", "L.L"))
    K = sea_cal.p0()[sea_cal.param_index("S.K")]
    w = math.sqrt(K / J)
    T = half_periods * math.pi / w
    u_max = sea_cal.p0()[sea_cal.param_index("M.u_max")]
    exact = u_max * (1 - math.cos(w * T)) if half_periods <= 1 else u_max * (2 + (1 - math.cos(w * T - math.pi)))
    spec = OcpSpec(("SEA",), tf=T, collocation=Collocation(scheme, 3, 30))
    sol = optimize(sea_cal, spec, params=p, n_starts=4)
    assert sol.success
    assert sol.objective == pytest.approx(exact, rel=2e-3)
    assert sol.objective <= exact * (1 + 1e-3)  # never above the true optimum


def test_zero_duration_phase_is_allowed(bsa_cal):
    """SEA-only is BRK->SEA with T_BRK = 0: the embedding, re-solved near the guess (the
    variant the floor repair uses), solves to >= SEA."""
    p = bsa_cal.p0()
    sea = optimize(bsa_cal, make_spec(("SEA",), tf=0.4), n_starts=3)
    spec = make_spec(("BRK", "SEA"), tf=0.4)
    ocp = build_ocp(bsa_cal, spec)
    sol = ocp.solve(p, embed(sea.phases, spec.sequence), variant="careful")
    assert sol.success and sol.durations[0] >= 0
    assert sol.objective >= sea.objective - 1e-6


def test_one_solver_serves_a_sweep(bsa_cal):
    spec = make_spec(("BRK", "SEA"), tf=0.5, horizon=0.5)
    ocp = build_ocp(bsa_cal, spec)
    a = optimize(bsa_cal, dataclasses.replace(spec, tf=0.3), ocp=ocp, n_starts=3)
    assert len(prepend_rest(a.phases, 0.2)[0].t) == len(a.phases[0].t) + 1
    b = optimize(bsa_cal, spec, ocp=ocp, previous=a, n_starts=0)  # continuation only
    assert b.tf == pytest.approx(0.5)
    assert b.objective >= a.objective - 1e-6
    with pytest.raises(RequestError, match="structure|build a new"):
        ocp.solve(spec=OcpSpec(("SEA",), tf=0.5))


# --- consistency rules on a representative few points -----------------------------


@pytest.mark.ci
def test_consistency_tf_few_points(bsa_cal):
    sea = sweep(bsa_cal, ("SEA",), "tf", [0.3, 0.6], n_starts=4)
    bsa = sweep(bsa_cal, ("BRK", "SEA"), "tf", [0.3, 0.6], baseline=sea, n_starts=4)
    assert all(consistency(bsa, sea).values()), (bsa.objectives, sea.objectives)
    assert bsa.objectives[0] > sea.objectives[0] + 0.5  # the brake pays at short t_f


@pytest.mark.ci
def test_consistency_q0_point(bsa_cal):
    q0 = [math.radians(30)]
    sea = sweep(bsa_cal, ("SEA",), "q0", q0, n_starts=4)
    bsa = sweep(bsa_cal, ("STG", "SEA"), "q0", q0, baseline=sea, n_starts=4)
    assert bsa.objectives[0] >= sea.objectives[0] - 1e-6
    sol = bsa.solutions[0]
    assert sol.spec.objective_direction == -1 and sol.final_velocity < 0  # the way the link falls
    assert sol.tf <= 0.5 + 1e-7  # Ipopt relaxes bounds by 1e-8


@pytest.mark.slow
@pytest.mark.parametrize("params", ["paper", "calibrated"])
def test_consistency_full_sweeps(params):
    from testbed.studies.paper import reproduce

    rep = reproduce(params)
    assert all(rep.checks.values()), rep.checks


def test_reproduce_away_from_the_papers_points_tabulates_the_nearest(capsys):
    """`reproduce --tf 0.5 --q0 10deg` (neither t_f = 1 s nor q0 = 30 deg) was an internal error
    (an empty table); its table has the requested points, without the paper's values."""
    code, out, err = _cli(["reproduce", "--tf", "0.3", "--q0", "10deg", "--workers", "1"], capsys)
    assert code == 0, err
    rows = {line.split("  ")[0].strip(): line.split()[-2:] for line in out.splitlines()
            if line.startswith(("tf=", "q0="))}
    assert list(rows) == ["tf=0.3 BSA [rad/s]", "tf=0.3 SEA [rad/s]", "q0=10deg BSA [rad/s]", "q0=10deg SEA [rad/s]",
                          "q0=10deg switch [s]", "q0=10deg BRK→SEA [rad/s]"], out
    assert all(paper == "-" for paper, _ in rows.values())
    assert float(rows["tf=0.3 BSA [rad/s]"][1]) >= float(rows["tf=0.3 SEA [rad/s]"][1]) - 1e-3
    assert "VIOLATED" not in out


# --- the CLI ------------------------------------------------------------------------


def _cli(argv, capsys):
    from testbed.cli import main

    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_python_api_misuse_is_said_as_the_cli_says_it(bsa_cal):
    """From Python: a sequence as one string was read letter by letter ("no mode named 'B'"),
    an empty one was an IndexError, q0 = NaN was accepted (and failed in Ipopt), t_f = "1" was a
    TypeError, and a bad parameter name or value a bare ValueError."""
    from testbed.errors import InvalidValueError, RequestError, UnknownParameterError
    from testbed.optimal.launch import make_spec

    assert make_spec("BRK,SEA", tf=1.0, model=bsa_cal).sequence == ("BRK", "SEA")
    assert OcpSpec("BRK→SEA", tf=1.0).sequence == ("BRK", "SEA")
    for kwargs, message in (({"sequence": (), "tf": 1.0}, "the mode sequence is empty"),
                            ({"sequence": "", "tf": 1.0}, "the mode sequence is empty"),
                            ({"sequence": ("SEA",), "tf": "1"}, "t_f must be a number of seconds, got '1'"),
                            ({"sequence": ("SEA",), "tf": 1.0, "q0": float("nan")}, "q0 must be a finite angle"),
                            ({"sequence": ("SEA",), "tf": 1.0, "q0": "30deg"}, "q0 must be a finite angle")):
        with pytest.raises(RequestError, match=message):
            make_spec(model=bsa_cal, **kwargs)
    with pytest.raises(UnknownParameterError, match=r"no parameter 'S\.Kk' \(did you mean 'S\.K'\?\)"):
        bsa_cal.param_index("S.Kk")
    with pytest.raises(InvalidValueError, match=r"S\.K must be a number \(in N\*m/rad\), got 'stiff'"):
        bsa_cal.p0(**{"S.K": "stiff"})


def test_cli_rejects_zero_tf(capsys):
    code, _, err = _cli(["solve", str(CONFIGS / "bsa.tb"), "--sequence", "BRK,SEA", "--tf", "0"], capsys)
    assert code != 0 and "--tf must be positive" in err and "Traceback" not in err


def test_cli_unknown_mode(capsys):
    code, _, err = _cli(["solve", str(CONFIGS / "bsa.tb"), "--sequence", "BRK,SAE"], capsys)
    assert code != 0 and "did you mean 'SEA'" in err


def test_cli_solve_json(capsys, tmp_path):
    csv = tmp_path / "t.csv"
    code, out, err = _cli(["solve", str(CONFIGS / "sea.tb"), "--sequence", "SEA", "--tf", "0.3",
                           "--starts", "2", "--json", "--csv", str(csv)], capsys)
    assert code == 0, err
    data = json.loads(out)
    assert data["status"] == "Solve_Succeeded"
    assert data["simulation_mismatch"] < 0.01
    assert [l for l in csv.read_text().splitlines() if not l.startswith("#")][0].startswith("t [s],mode,")
    assert len([l for l in csv.read_text().splitlines() if not l.startswith("#")]) == 1 + 301


def test_cli_value_parsing():
    from testbed.cli.optimal import parse_value, parse_values

    assert parse_values("0.1:1.0:0.1", "--tf", "time") == pytest.approx([0.1 * i for i in range(1, 11)])
    assert parse_values("10:50:10deg", "--q0", "angle") == pytest.approx([math.radians(v) for v in (10, 20, 30, 40, 50)])
    assert parse_value("200ms", "--tf", "time") == pytest.approx(0.2)
    with pytest.raises(RequestError, match="wrong unit"):
        parse_value("30deg", "--tf", "time")
    with pytest.raises(RequestError, match="STEP > 0"):
        parse_values("1:0.1:0.1", "--tf", "time")


def test_cli_sweep_stays_monotone(capsys):
    code, out, err = _cli(["sweep", str(CONFIGS / "sea.tb"), "--sequence", "SEA", "--tf", "0.2:0.6:0.2",
                           "--params", "calibrated", "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)["results"][0]
    assert len(res["objectives"]) == 3
    assert all(b >= a - 1e-6 for a, b in zip(res["objectives"], res["objectives"][1:]))


def test_an_unrefined_sweep_gives_the_same_values_with_one_worker_or_two(sea_cal):
    """One problem, one answer: a single mode's values were split in halves over two processes,
    the lower half solved on its own horizon's grid (SEA-only on the BSA at 0.5 s: 4.1449 against
    4.1797 rad/s with one worker).  Now the same chain either way; one worker is this process."""
    import os

    from testbed.studies.sweep import sweep_with_baseline

    one, two = (sweep_with_baseline(sea_cal, None, ("SEA",), "tf", [0.2, 0.4, 0.6], workers=w)[0] for w in (1, 2))
    assert one.objectives == two.objectives
    assert [s.spec.collocation for s in one.solutions] == [s.spec.collocation for s in two.solutions]
    assert {s.info["pid"] for s in one.solutions} == {os.getpid()}


def test_a_sweep_of_a_sequence_whose_last_mode_cannot_launch(bsa_cal):
    """SEA->DEC: DEC alone cannot launch from rest, so it is no baseline; the sweep stopped with
    "DEC cannot launch" before any point was solved."""
    from testbed.studies.sweep import sweep_with_baseline

    # its prefix SEA is swept instead and embedded where the sequence lands below it (SEA->DEC
    # came out at 4.66 rad/s at t_f = 1 s without, against SEA's 5.88)
    values = []
    for workers in (1, 2):
        res = sweep_with_baseline(bsa_cal, None, ("SEA", "DEC"), "tf", [0.5, 1.0], workers=workers)
        assert len(res) == 2 and res[1].sequence == ("SEA",) and all(s.success for s in res[0].solutions)
        assert all(a >= b * (1 - 1e-6) for a, b in zip(res[0].objectives, res[1].objectives))
        assert res[0].objectives[1] >= res[0].objectives[0] - 1e-6
        values.append(res[0].objectives)
    assert values[0] == pytest.approx(values[1], rel=1e-3)  # one answer, one worker or two


def test_a_refined_sweep_point_is_not_below_its_refined_baseline(bsa_cal):
    """Refined one by one, BRK->SEA at t_f = 1 s (swept from 0.5 s) ended at 5.8778 rad/s beside
    SEA's 5.8874; a refined sweep's points and its baseline's are now single solves, and the
    rule BSA >= SEA holds between those."""
    from testbed.optimal.launch import solve_launch
    from testbed.studies.sweep import sweep_with_baseline

    main, base = sweep_with_baseline(bsa_cal, None, ("BRK", "SEA"), "tf", [0.5, 1.0], workers=2, refine=True)
    assert all(a >= b * (1 - 1e-6) for a, b in zip(main.objectives, base.objectives))
    solo = solve_launch(bsa_cal, make_spec(("BRK", "SEA"), tf=1.0, model=bsa_cal))
    assert main.objectives[1] == pytest.approx(solo.objective, rel=1e-9)


def test_mapped_build_is_the_same_nlp(bsa_cal):
    """The mapped build (one interval Function mapped over the intervals) states the NLP the SX
    build does: same decision vector, same rows in the same order, same warm re-solve."""
    import casadi as ca
    import numpy as np

    spec = make_spec(("BRK", "SEA"), tf=0.5, collocation=(Collocation("radau", 3, 4), Collocation("radau", 3, 12)))
    sx, mx = build_ocp(bsa_cal, spec, mapped=False), build_ocp(bsa_cal, spec, mapped=True)
    assert mx.mapped and not sx.mapped and sx.nw == mx.nw and sx.ng == mx.ng
    assert all((a == b).all() for a, b in zip(sx.idx_X, mx.idx_X)) and sx.idx_T == mx.idx_T
    assert sx._g_kind == mx._g_kind
    rng = np.random.default_rng(3)
    w = rng.normal(size=sx.nw) * 0.3
    pv = np.append(sx.params(None), 1.0)
    g = [np.array(ca.Function("g", [o._nlp["x"], o._nlp["p"]], [o._nlp["g"]])(w, pv)).ravel() for o in (sx, mx)]
    np.testing.assert_allclose(g[0], g[1], rtol=1e-12, atol=1e-12)
    coarse = optimize(bsa_cal, make_spec(("BRK", "SEA"), tf=0.5), n_starts=3, suffixes=False, ladder=False)
    a, b = sx.solve(None, coarse, spec=spec), mx.solve(None, coarse, spec=spec)
    assert a.objective == pytest.approx(b.objective, rel=1e-8)


@pytest.mark.parametrize("config", ["bsa.tb", "arm2_bsa.tb"])
def test_mapped_derivatives_are_casadis(config, monkeypatch):
    """The mapped build's Jacobian, Hessian and gradient, assembled from one interval's
    (`testbed.optimal.structured`) and evaluated as native code (`testbed.optimal.native`), equal
    CasADi's own derivatives of the same NLP at random points (a reset map between phases,
    several springs on the arm)."""
    import casadi as ca
    import numpy as np

    from testbed.compiler import compile_file
    from testbed.optimal import native
    from testbed.optimal.transcription import IPOPT_DEFAULTS

    model = compile_file(CONFIGS / config, params="calibrated")
    seq = ("BRK", "SEA") if config == "bsa.tb" else ("BRK|BRK", "SEA|BRK", "SEA|SEA")
    cols = tuple(Collocation("radau", 3, n) for n in (3, 4, 5)[:len(seq)])
    spec = make_spec(seq, tf=0.5, collocation=cols)
    mx = build_ocp(model, spec, mapped=True)
    if native.enabled() and not native._STATE["failure"]:
        assert all(b.rows_fn.class_name() == "External" for b in mx._structure[0])
    # CasADi differentiates the NLP's own graph: the one whose interval Functions are SX
    monkeypatch.setenv("TESTBED_NATIVE", "0")
    symbolic = build_ocp(model, spec, mapped=True)
    plain = ca.nlpsol("plain", "ipopt", symbolic._nlp, {"ipopt": dict(IPOPT_DEFAULTS), "print_time": False})
    rng = np.random.default_rng(11)
    for _ in range(3):
        w = rng.normal(size=mx.nw) * 0.3
        pv = np.append(mx.params(None) * rng.uniform(0.8, 1.2, model.n_params), rng.choice([-1.0, 1.0]))
        lam = rng.normal(size=mx.ng)
        sigma = rng.uniform(0.5, 2.0)
        for name, args in (("nlp_grad_f", (w, pv)), ("nlp_jac_g", (w, pv)), ("nlp_hess_l", (w, pv, sigma, lam))):
            ours = mx.solver.get_function(name)(*args)
            ours = ours if isinstance(ours, (tuple, list)) else [ours]
            ref = plain.get_function(name)(*args)
            ref = ref if isinstance(ref, (tuple, list)) else [ref]
            for a, b in zip(ours, ref):
                np.testing.assert_allclose(np.array(ca.densify(a)), np.array(ca.densify(b)), rtol=1e-10, atol=1e-10,
                                           err_msg=name)


@pytest.mark.slow
@pytest.mark.ci
def test_a_refined_sweep_point_is_the_solve_of_that_point(sea_cal):
    """Issue 9 item 1: `sweep` (refined by default) and `solve` agree within 0.1 % on the same problem."""
    from testbed.optimal.launch import solve_launch
    from testbed.studies.sweep import sweep_with_baseline

    # (on sea.tb, another config than the BSA test below; a refined sweep's point is now the solve
    # of its problem, so the two agree wherever the solve's refinement converges)
    values = [0.2, 0.3]
    res = sweep_with_baseline(sea_cal, None, ("SEA",), "tf", values, workers=1, refine=True)[0]
    for v, sol in zip(values, res.solutions):
        alone = solve_launch(sea_cal, make_spec(("SEA",), tf=v), check=False)
        assert sol.objective == pytest.approx(alone.objective, rel=1e-3)
        assert sol.info["discretization"]["converged"]


@pytest.mark.slow
@pytest.mark.ci
def test_a_refined_sweep_point_is_the_solve_of_that_point_on_one_worker_or_two(bsa_cal):
    """Continued along the sweep on the 1 s horizon's grid and refined from there, SEA at 0.6 s
    ended at 4.7842 rad/s against `solve`'s 4.7905 (0.13 %), and on sea.tb at 0.8 s 0.17 % apart:
    a refined sweep's point is now `solve_launch` of its problem, wherever it runs."""
    from testbed.optimal.launch import solve_launch
    from testbed.studies.sweep import sweep_with_baseline

    alone = solve_launch(bsa_cal, make_spec(("SEA",), tf=0.6, model=bsa_cal), check=False)
    for workers in (1, 2):
        res = sweep_with_baseline(bsa_cal, None, ("SEA",), "tf", [0.6, 1.0], workers=workers, refine=True)
        assert len(res) == 1 and res[0].values == [0.6, 1.0]
        point = res[0].solutions[0]
        assert point.objective == pytest.approx(alone.objective, rel=1e-9)
        assert point.info["discretization"]["grid"] == alone.info["discretization"]["grid"]
        assert res[0].objectives[1] >= point.objective


@pytest.mark.parametrize("config, missing", [("sea.tb", "BRK, STG"), ("two_springs.tb", "BRK, STG")])
def test_reproduce_on_a_configuration_without_the_bsas_modes_says_so(config, missing, capsys):
    """`reproduce --file configs/sea.tb` stopped at "no mode named 'BRK'" without saying why a mode
    was wanted (the experiments compare BRK->SEA and STG->SEA with SEA)."""
    code, _, err = _cli(["reproduce", "--file", str(CONFIGS / config)], capsys)
    assert code == 2 and f"has no mode {missing}" in err and "reproduce runs the paper's experiments on a BSA" in err


def test_a_single_joints_mode_given_to_an_arm_says_how_an_arms_modes_are_named(capsys):
    code, _, err = _cli(["solve", str(CONFIGS / "arm2_bsa.tb"), "--sequence", "BRK,SEA"], capsys)
    assert code == 2 and "an arm's modes name every joint's mode, shoulder|elbow (e.g. BRK|BRK)" in err
    assert "`testbed throw` takes a sequence per joint" in err


def test_a_mode_twice_in_a_row_is_refused_with_its_reason(capsys, tmp_path):
    """`solve --sequence SEA,SEA` solved SEA on another grid (4.1794 against SEA's 4.1817 rad/s
    at t_f = 0.5 s, reported as collapsed); the search never enumerates such a sequence."""
    from testbed.optimal.throw import parse_sequences
    from testbed.studies.explore import load_study
    from testbed import compile_file

    code, _, err = _cli(["solve", str(CONFIGS / "bsa.tb"), "--sequence", "BRK,BRK,SEA", "--tf", "0.5"], capsys)
    assert code == 2 and "BRK→BRK→SEA: BRK twice in a row is one BRK phase" in err
    with pytest.raises(RequestError, match="SEA twice in a row"):
        make_spec("SEA,SEA", tf=0.5)
    with pytest.raises(RequestError, match="joint shoulder: BRK twice in a row"):
        parse_sequences(compile_file(CONFIGS / "arm2_bsa.tb"), ["shoulder=BRK,BRK,SEA", "elbow=SEA"])
    with pytest.raises(RequestError, match=r"s\.yaml: sequences\.BSA: STG→STG→SEA: STG twice in a row"):
        load_study(study_file(tmp_path, "[[STG, STG, SEA]]"))


def test_reproduce_with_overrides_says_how_to_give_them():
    """`reproduce(params={...})` had been refused with advice for sweeps; it names the ways the
    paper's experiments take other values (a YAML set, a .tb file), and the override given."""
    from testbed.studies.paper import reproduce

    with pytest.raises(RequestError, match=r"S\.K = 12\.0 here.*params='my_set\.yaml'.*source='my_bsa\.tb'"):
        reproduce(params={"S.K": 12.0}, workers=1)
