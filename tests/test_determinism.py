"""The same request gives the same answer, run to run."""

import numpy as np

from testbed.optimal.launch import make_spec
from testbed.optimal.globalize import optimize
from testbed.compiler import compile_text

from conftest import CONFIGS


def test_same_solve_twice_gives_identical_results():
    results = []
    for _ in range(2):
        model = compile_text((CONFIGS / "bsa.tb").read_text(), params="calibrated")  # fresh model and solver
        sol = optimize(model, make_spec(("BRK", "SEA"), tf=0.4))
        results.append((sol.objective, tuple(sol.durations), sol.w.copy()))
    assert results[0][0] == results[1][0]
    assert results[0][1] == results[1][1]
    np.testing.assert_array_equal(results[0][2], results[1][2])
