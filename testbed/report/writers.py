"""Files a researcher uses: the 1 kHz trajectory table (CSV and MATLAB .mat)
and the JSON summary of a `Solution`."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from testbed.model import CasadiModel
from testbed.optimal.ocp import Solution, split_outputs

__all__ = ["trajectory_table", "write_csv", "write_mat", "summary", "write_json"]

def trajectory_table(model: CasadiModel, sol: Solution, rate: float = 1000.0) -> dict:
    """The trajectory resampled at `rate` Hz (collocation polynomials).

    Columns: ``t``, ``mode`` (phase mode name), ``cmd_<switch>`` (1 engaged,
    0 released; engage edges moved earlier by the switch's ``delay_engage``,
    release edges by its ``delay_release``, so that the switch changes state
    at the optimal switching time), the states, ``phi_<s>``,
    the controls, ``tau_s_<s>``, ``lambda_<i>`` (constraint torques of the
    active mode, 0 for absent rows), ``E_kin``, ``E_pot``.
    """
    n = int(math.floor(sol.tf * rate + 1e-9)) + 1
    t = np.arange(n) / rate
    X, U, P = sol.sample(t)
    p = sol.params
    cols: dict = {"t": t, "mode": [sol.sequence[i] for i in P]}
    val = dict(zip(model.param_names, p))
    engaged = [set(model.mode(m).engaged) for m in sol.sequence]
    for sw in model.switches:
        cols[f"cmd_{sw.name}"] = _command(sol, t, [sw.name in e for e in engaged],
                                          float(val[sw.delay_engage]) if sw.delay_engage else 0.0,
                                          float(val[sw.delay_release]) if sw.delay_release else 0.0)
    for i, name in enumerate(model.state_names):
        cols[name] = X[:, i]
    out = model.functions["outputs"].map(n)
    phi, tau, ekin, epot = split_outputs(model, out(X.T, U.T, p))
    phi, tau = np.array(phi).reshape(-1, n), np.array(tau).reshape(-1, n)
    for s, spring in enumerate(model.springs):
        cols[f"phi_{spring.name}"] = phi[s]
    for j, name in enumerate(model.control_names):
        cols[name] = U[:, j]
    for s, spring in enumerate(model.springs):
        cols[f"tau_s_{spring.name}"] = tau[s]
    nl = max((len(m.constraint_matrix) for m in model.modes), default=0)
    lam = np.zeros((n, nl))
    for ph, mode in enumerate(sol.sequence):
        idx = np.where(P == ph)[0]
        if len(idx) == 0 or nl == 0:
            continue
        f = model.lam(mode).map(len(idx))
        L = np.array(f(X[idx].T, U[idx].T, p)).reshape(-1, len(idx))
        lam[idx, :L.shape[0]] = L.T
    for i in range(nl):
        cols[f"lambda_{i + 1}"] = lam[:, i]
    cols["E_kin"] = np.array(ekin).ravel()
    cols["E_pot"] = np.array(epot).ravel()
    return cols


def _command(sol: Solution, t: np.ndarray, on: list[bool], delay_engage: float, delay_release: float) -> np.ndarray:
    """One switch's 0/1 command at times t: every change of its state between phases
    (zero-length phases skipped) is commanded the direction's delay earlier."""
    starts = np.concatenate([[0.0], np.cumsum(sol.durations)])
    kept = [i for i, T in enumerate(sol.durations) if T > 0] or [len(sol.durations) - 1]
    state = on[kept[0]]
    edges = []
    for a, b in zip(kept[:-1], kept[1:]):
        if on[b] != on[a]:
            edges.append((starts[b] - (delay_engage if on[b] else delay_release), on[b]))
    cmd = np.full(len(t), 1 if state else 0)
    for te, new in sorted(edges):
        cmd[t >= te - 1e-12] = 1 if new else 0
    return cmd


def write_csv(model: CasadiModel, sol: Solution, path: str | Path, rate: float = 1000.0) -> Path:
    """Write `trajectory_table` as CSV (header row, one sample per line)."""
    cols = trajectory_table(model, sol, rate)
    path = Path(path)
    names = list(cols)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(len(cols["t"])):
            w.writerow([cols[k][i] if k == "mode" else
                        (int(cols[k][i]) if k.startswith("cmd_") else f"{float(cols[k][i]):.9g}")
                        for k in names])
    return path


def write_mat(model: CasadiModel, sol: Solution, path: str | Path, rate: float = 1000.0) -> Path:
    """The same trajectory as a MATLAB .mat file (column vectors plus metadata)."""
    from scipy.io import savemat

    cols = trajectory_table(model, sol, rate)
    modes = list(sol.sequence)
    data = {k: (np.array([modes.index(m) + 1 for m in v], dtype=float)[:, None] if k == "mode"
                else np.asarray(v, dtype=float)[:, None]) for k, v in cols.items()}
    data["mode_names"] = np.array(modes, dtype=object)
    data["durations"] = np.array(sol.durations, dtype=float)
    data["switch_times"] = np.array(sol.switch_times, dtype=float)
    data["final_velocity"] = float(sol.final_velocity)
    savemat(str(path), data, oned_as="column")
    return Path(path)


def summary(sol: Solution) -> dict:
    """JSON-ready summary: status, objective, velocities, durations, effort, checks."""
    sim = sol.info.get("simulation", {})
    return {
        "model": sol.model_name,
        "sequence": list(sol.sequence),
        "status": sol.status,
        "objective": sol.objective,
        "final_link_velocity": sol.final_velocity,
        "direction": sol.spec.objective_direction,
        "tf": sol.tf,
        "tf_fixed": sol.spec.tf is not None,
        "q0_rad": sol.spec.q0,
        "phase_durations": list(map(float, sol.durations)),
        "switch_times": list(map(float, sol.switch_times)),
        "iterations": sol.iterations,
        "iterations_total": sol.info.get("iterations_total", sol.iterations),
        "wall_time": sol.info.get("wall_time_total", sol.wall_time),
        "wall_time_best_start": sol.wall_time,
        "simulation_mismatch": sim.get("mismatch"),
        "simulation": sim,
        "replay": sol.info.get("replay"),
        "energy": sol.info.get("energy"),
        "starts": sol.info.get("starts", []),
    }


def write_json(sol: Solution, path: str | Path) -> Path:
    Path(path).write_text(json.dumps(summary(sol), indent=2, default=float) + "\n")
    return Path(path)
