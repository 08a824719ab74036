"""Compatibility: the problem statement and its transcription, under their old module name.

The statement lives in `testbed.optimal.problem`, the direct-collocation
method in `testbed.optimal.transcription`.
"""

from testbed.optimal.problem import (OBJECTIVES, Collocation, OcpSpec, PhaseTrajectory, ProblemData,  # noqa: F401
                                     initial_state, launch_refusal, params_vector, problem_data, spec_data,
                                     split_outputs, terminal_value, velocity_index, velocity_of)
from testbed.optimal.transcription import (IPOPT_DEFAULTS, SUCCESS_STATUSES, Ocp, Solution, _sx,  # noqa: F401
                                           build_ocp)

__all__ = ["OBJECTIVES", "Collocation", "OcpSpec", "PhaseTrajectory", "ProblemData", "initial_state", "launch_refusal",
           "params_vector", "problem_data", "spec_data", "split_outputs", "terminal_value", "velocity_index",
           "velocity_of", "IPOPT_DEFAULTS", "SUCCESS_STATUSES", "Ocp", "Solution", "_sx", "build_ocp"]
