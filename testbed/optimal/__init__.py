"""From a compiled model to a certified optimal launch.

ocp        the problem statement (`OcpSpec`) and its direct-collocation transcription (`Ocp`)
globalize  many starts, embeddings and continuation: the best of many local optima
simulate   forward simulation of the hybrid system; replays with hysteresis and delays
audit      energy audit of a solution
launch     `make_spec` and `solve_launch`: one launch problem, stated, solved and verified
values     request values from text (30deg, 200ms) and ranges (0.1:1.0:0.1), for the CLI and studies
"""
