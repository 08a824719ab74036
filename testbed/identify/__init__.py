"""From hardware back to the model: measured runs, replay and comparison, identification.

    data       run logs (CSV / .mat) -> checked `Run` in SI units; `write_run`
    replay     the logged commands on the model: delays, hysteresis, sensitivities
    compare    measured vs simulated: RMS per channel, final speed, best time shift
    fit        nonlinear least squares over the hybrid simulation; fitted parameter sets
    plans      command sequences of the paper's identification experiments (Sec. III-D)
"""
