"""Solver failures: each Ipopt status is its own error class and exit code."""

import pytest

from testbed.errors import (EXIT_CODES, EvaluationError, InfeasibleProblemError, MaxIterationsError,
                            RestorationFailedError, SolverError, solver_error)
from testbed.optimal.ocp import Collocation, OcpSpec, build_ocp

from conftest import compiled


@pytest.mark.parametrize("status, cls, code", [
    ("Maximum_Iterations_Exceeded", MaxIterationsError, 4),
    ("Restoration_Failed", RestorationFailedError, 5),
    ("Infeasible_Problem_Detected", InfeasibleProblemError, 6),
    ("Invalid_Number_Detected", EvaluationError, 7),
    ("Error_In_Step_Computation", SolverError, 3),
])
def test_status_maps_to_class_and_exit_code(status, cls, code):
    err = solver_error(status, "phase SEA")
    assert type(err) is cls and err.exit_code == code and err.status == status and code in EXIT_CODES


def test_iteration_limit_is_reported_as_such():
    model = compiled("M-S-L\nL: Link(a = rigid)", "calibrated").model
    ocp = build_ocp(model, OcpSpec(("SEA",), tf=0.5, collocation=Collocation(intervals=10), ipopt={"max_iter": 2}))
    with pytest.raises(MaxIterationsError) as info:
        ocp.solve()
    assert info.value.exit_code == 4 and "Maximum_Iterations_Exceeded" in info.value.message
    assert "in phase 1 (SEA)" in info.value.message  # names where the iterate is worst


def test_infeasible_floor_is_reported_with_its_class():
    model = compiled("M-S-L\nL: Link(a = rigid)", "calibrated").model
    ocp = build_ocp(model, OcpSpec(("SEA",), tf=0.2, collocation=Collocation(intervals=10)))
    with pytest.raises(InfeasibleProblemError) as info:
        ocp.solve(floor=100.0)  # 100 rad/s in 0.2 s: Ipopt proves it infeasible (deterministic: one BLAS thread)
    assert info.value.exit_code == 6 and info.value.status == "Infeasible_Problem_Detected"
    assert info.value.status in info.value.message


def test_errors_cross_process_boundaries_whole():
    """Workers (`fork_map`, searches, sweeps) send errors back pickled: class, status, position kept."""
    import pickle

    from testbed.errors import ConfigSyntaxError, SourcePosition, solver_error

    err = pickle.loads(pickle.dumps(solver_error("Restoration_Failed", "phase SEA")))
    assert type(err).__name__ == "RestorationFailedError" and err.status == "Restoration_Failed"
    assert err.exit_code == 5 and str(err) == "phase SEA"
    syn = pickle.loads(pickle.dumps(ConfigSyntaxError("bad", SourcePosition("a.tb", 3, 7), source="x\ny\nz")))
    assert str(syn) == "a.tb:3:7: bad" and syn.render().endswith("^")


def test_nans_in_evaluations_are_said_once_not_per_evaluation(tmp_path):
    """A near-massless link (1e-30 kg m^2) makes every start's evaluations NaN: CasADi printed a
    warning line per evaluation, about 80 of them interleaved from two workers, before the
    message; now the command says Ipopt's status per start in its one error line (exit 7)."""
    import subprocess
    import sys

    tb = tmp_path / "tiny.tb"
    tb.write_text("M-S-L\nL: Link(a = rigid, L = 1e-30 kg*m^2)\n"
                  "S: Spring(S_o = 0 kg*m^2, T_i = 0 kg*m^2, T_o = 0 kg*m^2)\n")
    run = subprocess.run([sys.executable, "-m", "testbed", "solve", str(tb), "--sequence", "SEA", "--tf", "0.3",
                          "--no-refine"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode == 7, run.stderr
    assert "CasADi" not in run.stderr and len(run.stderr.strip().splitlines()) == 1
    assert run.stderr.startswith("error: no start converged") and "Invalid_Number_Detected" in run.stderr


def test_numpys_overflow_warning_does_not_reach_the_terminal(tmp_path):
    """g = 1e300 m/s^2: numpy's "RuntimeWarning: overflow encountered in dot" and its source line
    had come before the command's message."""
    import subprocess
    import sys

    tb = tmp_path / "g.tb"
    tb.write_text("M-S-L\nL: Link(a = rigid)\noption g = 1e300 m/s^2\n")
    run = subprocess.run([sys.executable, "-m", "testbed", "solve", str(tb), "--sequence", "SEA", "--tf", "0.3",
                          "--no-refine"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert run.returncode != 0 and run.stderr.startswith("error: "), run.stderr
    assert "Warning" not in run.stderr and len(run.stderr.strip().splitlines()) == 1
