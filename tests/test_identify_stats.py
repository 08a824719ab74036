"""Identification statistics: what the data cannot see beyond their noise, standard errors
from the final fit's own residuals, an unconverged fit's written set, diverged replays."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from conftest import CONFIGS
from testbed.cli.main import main

BSA = "M-S-B-C-L"


@pytest.fixture(scope="module")
def truth_h():
    import testbed

    return testbed.compile_text(BSA, params="calibrated", hysteresis=True)


@pytest.fixture(scope="module")
def hysteresis_run(truth_h):
    """The brake holds the spring output and the clutch is open all along: the link hangs at
    rest in STG, its q is encoder noise only (1e-3 rad)."""
    from testbed.identify.plans import plan, synthetic_run

    p = truth_h.p0()
    return synthetic_run(truth_h, plan(truth_h, "hysteresis", p, cycles=1), p, seed=2)


@pytest.fixture(scope="module")
def delay_run(truth_h):
    from testbed.identify.plans import plan, synthetic_run

    p = truth_h.p0()
    return synthetic_run(truth_h, plan(truth_h, "delay", p), p, seed=1)


# --- 1. a parameter the data see only through noise ------------------------------------------


@pytest.mark.parametrize("params", ["calibrated", "paper"])
def test_a_link_hanging_at_rest_does_not_identify_its_inertia(hysteresis_run, params):
    """L.L alone had passed the (relative) zero-sensitivity test against itself and been fitted
    into the noise: 0.052 -> 0.0049 +- 8.8e-05 from the truth, not flagged."""
    import testbed
    from testbed.identify.fit import fit, library_bounds

    m = testbed.compile_text(BSA, params=params, hysteresis=True)
    res = fit(m, [hysteresis_run], ["L.L"], bounds=library_bounds(m, BSA))
    start = m.p0()[m.param_index("L.L")]
    assert res.identifiable == [False] and res.frozen == [True]
    assert "beyond noise" in res.reasons[0] and "kept at its start value" in res.reasons[0]
    assert res.estimate[0] == start and math.isinf(res.std_error[0])


def test_the_likelihood_ratio_check_flags_a_fit_into_the_noise_by_itself(truth_h, monkeypatch):
    """Without the sensitivity test, the fit of the newcomer's run (2 cycles, seed 2) moves L.L
    from the truth 0.052 to 0.0049, "+- 8.8e-05"; putting it back raises the weighted residual by
    less than noise alone would (chi-square about 2 < 3.84, 1 dof): flagged, no standard error."""
    import testbed
    from testbed.identify import fit as fitmod
    from testbed.identify.plans import plan, synthetic_run

    p = truth_h.p0()
    run = synthetic_run(truth_h, plan(truth_h, "hysteresis", p, cycles=2), p, seed=2)
    monkeypatch.setattr(fitmod, "NOISE_SENSITIVITY", 0.0)
    m = testbed.compile_text(BSA, params="calibrated", hysteresis=True)
    res = fitmod.fit(m, [run], ["L.L"], bounds=fitmod.library_bounds(m, BSA))
    assert res.converged and res.estimate[0] < 0.01  # the fit into the noise
    assert res.identifiable == [False], (res.estimate, res.std_error, res.reasons)
    assert "noise alone" in res.reasons[0] and math.isinf(res.std_error[0])


def test_a_seen_parameter_is_not_taken_for_noise(hysteresis_run):
    """The spring's hysteresis factor acts on every torque sample: fitted and identifiable."""
    import testbed
    from testbed.identify.fit import fit

    m = testbed.compile_text(BSA, params="calibrated", hysteresis=True)
    res = fit(m, [hysteresis_run], ["S.alpha"], p0=m.p0(**{"S.alpha": 0.06}))
    assert res.identifiable == [True] and res.frozen == [False]
    assert res.estimate[0] == pytest.approx(0.08, rel=0.1)


# --- 2. the noise levels and standard errors are the final fit's ------------------------------


def test_sigma_is_the_final_residuals(delay_run):
    """sigma had been round 1's residuals (q 0.053 rad after a round 1 stuck in a local minimum,
    truth 1e-3), and every standard error scaled with it."""
    import testbed
    from testbed.identify.fit import fit, library_bounds

    m = testbed.compile_text(BSA, params="calibrated", hysteresis=True)
    names = ["B.delay_engage", "C.delay_engage"]
    res = fit(m, [delay_run], names, p0=m.p0(**{n: 0.0 for n in names}), bounds=library_bounds(m, BSA))
    assert res.converged
    for sig, rms in zip(res.sigma, res.rms):
        assert sig.keys() == rms.keys()
        for c in sig:
            assert sig[c] == pytest.approx(max(rms[c], 1e-12), rel=1e-9), c
    assert res.sigma[0]["q"] < 2e-3  # the encoders' 1e-3 rad
    # the cost is in those weights: about half a sample count
    m_samples = sum(len(v) for v in delay_run.measured.values())
    assert res.cost == pytest.approx(0.5 * m_samples, rel=0.05)


def test_standard_errors_do_not_depend_on_the_start(delay_run):
    """All four delays from 0 ms and from 50 ms: the same estimates, the same errors
    (they had been 10-13 times larger from 0 ms).  Not to the digit: the two optima differ by
    ~0.01 ms, and a delay's sensitivity depends on where its event falls in the sample."""
    import testbed
    from testbed.identify.fit import fit, library_bounds

    m = testbed.compile_text(BSA, params="calibrated", hysteresis=True)
    names = ["B.delay_engage", "B.delay_release", "C.delay_engage", "C.delay_release"]
    b = library_bounds(m, BSA)
    res = [fit(m, [delay_run], names, p0=m.p0(**{n: d for n in names}), bounds=b) for d in (0.0, 0.05)]
    assert all(r.converged for r in res)
    for a, c in zip(res[0].std_error, res[1].std_error):
        assert a == pytest.approx(c, rel=0.25)
    for a, c, s in zip(res[0].estimate, res[1].estimate, res[1].std_error):
        assert abs(a - c) < 2 * s


# --- 3. an unconverged fit's parameter set --------------------------------------------------


def test_an_unconverged_fit_does_not_recommend_its_set(delay_run, tmp_path, capsys, truth_h):
    from testbed.identify.data import write_run

    data = write_run(delay_run, truth_h, tmp_path / "delay_run.csv")
    out = tmp_path / "mi.yaml"
    argv = ["identify", str(CONFIGS / "bsa.tb"), "--data", str(data), "--params", "calibrated", "--hysteresis",
            "--fit", "B.delay_engage,C.delay_engage", "--max-iterations", "2", "-o", str(out)]
    assert main(argv) == 3
    cap = capsys.readouterr()
    assert "use it with --params" not in cap.out + cap.err
    assert "did not converge" in cap.err and "do not use it" in cap.err
    text = out.read_text()  # still written, saying so at the top
    assert text.splitlines()[2].startswith("# NOT CONVERGED")


# --- 4. a diverged replay is a large finite residual, without raw warnings --------------------


def test_a_diverged_replay_gives_a_bounded_residual_without_warnings(truth_h, hysteresis_run):
    """L.L = 1e-5 kg m^2 makes the fixed-step replay diverge to ~1e298: the residual had been
    left at that size, and scipy's cost ``np.dot(f, f)`` printed "overflow encountered in dot"."""
    from testbed.identify.fit import RESIDUAL_CAP, _Problem
    from testbed.identify.replay import Replayer

    p = truth_h.p0()
    prob = _Problem(truth_h, [hysteresis_run], ["L.L"], p, Replayer(truth_h))
    theta = prob.theta0(p)
    theta[0] = 1e-5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = prob.residual(theta)
        J = prob.jacobian(theta)
        cost = 0.5 * np.dot(r, r)
        JtJ = J.T @ J
    assert np.all(np.isfinite(r)) and np.abs(r).max() <= RESIDUAL_CAP
    assert math.isfinite(cost) and np.all(np.isfinite(JtJ))
