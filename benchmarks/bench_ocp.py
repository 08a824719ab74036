"""Benchmark of the optimal-launch stage (not a timed test).

Prints, for the BSA (BRK->SEA) and SEA points at t_f = 1 s and the q0 = 30 deg
points: median per-solve wall time and Ipopt iterations over repeats (single
NLP solves from the globalization's starts, and the whole globalized solve),
the total of `reproduce` (both experiments, both actuators, 2 workers), the
full-sweep consistency checks, and the ratio against a plain single-start
CasADi Opti formulation of the same BSA BRK->SEA problem written below.

The stiff chain configs/two_springs.tb (issue 9 item 5): the certified B->SEA
solve, median over 3, against the plain degree-3 grid (`--only two_springs`).

    python benchmarks/bench_ocp.py [--params calibrated] [--repeats 5] [--quick] [--only two_springs|certified]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import casadi as ca
import numpy as np

from testbed import compile_file
from testbed.optimal.launch import make_spec, solve_launch
from testbed.studies.paper import reproduce
from testbed.optimal.globalize import optimize
from testbed.optimal.transcription import build_ocp

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "bsa.tb"
TWO_SPRINGS = CONFIG.parent / "two_springs.tb"


def plain_opti(model, tf: float = 1.0, n1: int = 10, n2: int = 30, d: int = 3):
    """BRK->SEA as a textbook Opti problem: Radau collocation, cold start at x0,
    default Ipopt options, MX without expand.  Returns (objective, iters, seconds, status)."""
    p = model.p0()
    val = dict(zip(model.param_names, p))
    tau = np.append(0, ca.collocation_points(d, "radau"))
    C = np.zeros((d + 1, d + 1))
    for r in range(d + 1):
        c = np.poly1d([1.0])
        for s in range(d + 1):
            if s != r:
                c *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        dc = np.polyder(c)
        for j in range(d + 1):
            C[r, j] = dc(tau[j])
    opti = ca.Opti()
    nx = model.nx
    T = [opti.variable(), opti.variable()]
    x_end = None
    for ph, (mode, N) in enumerate((("BRK", n1), ("SEA", n2))):
        f = model.f(mode)
        h = T[ph] / N
        Xs = opti.variable(nx, N * (d + 1) + 1)
        U = opti.variable(1, N)
        if ph == 0:
            opti.subject_to(Xs[:, 0] == np.zeros(nx))
        else:
            opti.subject_to(Xs[:, 0] == model.g(mode)(x_end, p))
        for k in range(N):
            base = k * (d + 1)
            for j in range(1, d + 1):
                dx = sum(C[r, j] * Xs[:, base + r] for r in range(d + 1))
                opti.subject_to(dx == h * f(Xs[:, base + j], U[k], p))
                phi = Xs[0, base + j] - Xs[1, base + j]
                opti.subject_to(opti.bounded(-val["S.phi_max"], phi, val["S.phi_max"]))
            opti.subject_to(Xs[:, base + d + 1] == Xs[:, base + d])
        opti.subject_to(opti.bounded(-val["M.u_max"], U, val["M.u_max"]))
        opti.subject_to(opti.bounded(-val["M.theta_max"], Xs[0, :], val["M.theta_max"]))
        opti.subject_to(T[ph] >= 0)
        opti.set_initial(T[ph], tf / 2)
        x_end = Xs[:, -1]
    opti.subject_to(T[0] + T[1] == tf)
    opti.minimize(-x_end[model.link_velocity_index])
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "max_iter": 3000,
                                                 "max_wall_time": 120.0})
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        obj, status = -float(sol.value(opti.f)), "Solve_Succeeded"
    except RuntimeError:
        obj, status = -float(opti.debug.value(opti.f)), opti.stats()["return_status"]
    wall = time.perf_counter() - t0
    return obj, opti.stats()["iter_count"], wall, status


def bench_point(model, spec, repeats, label):
    sol = optimize(model, spec)
    ocp = build_ocp(model, spec)
    # a single NLP solve from the globalization's winning start
    best_start = max((s for s in sol.info["starts"] if s["status"].startswith("Solve")), key=lambda s: s["objective"])
    per_start = [s["wall_time"] for s in sol.info["starts"]]
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ws = ocp.solve(model.p0(), sol, spec=spec)
        warm.append(time.perf_counter() - t0)
    glob = []
    for _ in range(max(1, repeats // 2)):
        t0 = time.perf_counter()
        optimize(model, spec, ocp=ocp)
        glob.append(time.perf_counter() - t0)
    print(f"{label:<28} v = {sol.objective:7.4f} rad/s   durations {np.round(sol.durations, 3)}")
    print(f"{'':<28} single NLP solve: median {statistics.median(per_start):.3f} s over {len(per_start)} starts "
          f"(iterations median {statistics.median([s['iterations'] for s in sol.info['starts']]):.0f}); "
          f"winning start '{best_start['start']}' {best_start['wall_time']:.3f} s / {best_start['iterations']} it")
    print(f"{'':<28} warm re-solve median {statistics.median(warm):.3f} s ({ws.iterations} it); "
          f"globalized solve median {statistics.median(glob):.2f} s ({len(sol.info['starts'])} starts)")
    return sol, statistics.median(per_start), statistics.median(glob)


def bench_certified(model, repeats):
    """Issue 9's figure: the in-process globalized and certified BRK->SEA solve at t_f = 1 s
    (suffix embedding, ladder, starts, mesh refinement, simulation), median over repeats;
    the first run builds the NLPs, later ones reuse them (`testbed.optimal.refine.cached_ocp`)."""
    walls, sol = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = solve_launch(model, make_spec(("BRK", "SEA"), tf=1.0))
        walls.append(time.perf_counter() - t0)
    d, c = sol.info["discretization"], sol.info["certificate"]
    eff = sol.info.get("effort", {})
    print(f"certified solve_launch BRK->SEA t_f = 1 s: v = {sol.objective:.4f} rad/s ({sol.label}), "
          f"first {walls[0]:.2f} s, median {statistics.median(walls):.2f} s over {repeats}; "
          f"Ipopt runs {eff.get('ipopt_runs', '?')}, iterations {eff.get('iterations', '?')}; grid {d['grid']}, "
          f"error {d['error_estimate']}, confidence {c['confidence']} ({c['agree']}/{c['starts']})")
    return statistics.median(walls)


def bench_two_springs(params: str, repeats: int = 3):
    """Issue 9 item 5: the certified B->SEA solve of configs/two_springs.tb at t_f = 1 s
    (K2 = 30 N*m/rad on a light shaft) on the stiffness-sized default grid (`make_spec(...,
    model=)`), median over `repeats`; then once on the plain degree-3 grid (`make_spec` without
    the model: the grid before issue 9 item 5) as the baseline."""
    model = compile_file(TWO_SPRINGS, params=params)

    def once(spec):
        t0 = time.perf_counter()
        sol = solve_launch(model, spec)
        return time.perf_counter() - t0, sol

    def line(label, walls, sol, spec):
        d, eff = sol.info["discretization"], sol.info.get("effort", {})
        print(f"two_springs B->SEA t_f = 1 s, {label}: v = {sol.objective:.4f} rad/s "
              f"(durations {np.round(sol.durations, 3)}), median {statistics.median(walls):.1f} s over {len(walls)} "
              f"({', '.join(f'{w:.1f}' for w in walls)}); Ipopt runs {eff.get('ipopt_runs', '?')}, "
              f"iterations {eff.get('iterations', '?')}; start grid "
              f"{[(c.degree, c.intervals) for c in spec.collocation]} -> final {d['grid']}, "
              f"simulation mismatch {100 * sol.info['simulation']['mismatch']:.3f} %, "
              f"error estimate {d['error_estimate']}, converged {d['converged']}")

    spec = make_spec(("B", "SEA"), tf=1.0, model=model)
    runs = [once(spec) for _ in range(repeats)]
    line("stiffness-sized grid", [w for w, _ in runs], runs[-1][1], spec)
    plain = make_spec(("B", "SEA"), tf=1.0)
    wall, sol = once(plain)
    line("plain degree-3 grid", [wall], sol, plain)
    return statistics.median(w for w, _ in runs)


def bench_cli(repeats):
    """A whole `testbed solve` (a fresh process) against `python -c "import testbed"`."""
    import subprocess
    import sys

    import os

    root = Path(__file__).resolve().parent.parent
    # as an installed package runs: with its modules' bytecode (pip writes it; a shell with
    # PYTHONDONTWRITEBYTECODE=1 would compile some 40 modules in every run, 0.1 s)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}

    def run(cmd):
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=root, check=True, capture_output=True, env=env)
        return time.perf_counter() - t0

    solve = [sys.executable, "-m", "testbed", "solve", str(CONFIG), "--sequence", "BRK,SEA", "--tf", "1",
             "--params", "calibrated"]
    run(solve)  # the first run writes the bytecode, the compiled model and the native libraries
    floor = statistics.median(run([sys.executable, "-c", "import testbed"]) for _ in range(repeats))
    whole = statistics.median(run(solve) for _ in range(max(1, repeats // 2)))
    print(f"testbed solve BRK,SEA --tf 1: median {whole:.2f} s; import floor {floor:.2f} s; "
          f"above the floor {whole - floor:.2f} s")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--params", default="calibrated")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="skip reproduce")
    ap.add_argument("--only", choices=["two_springs", "certified"], help="run one measurement only")
    args = ap.parse_args()
    if args.only == "two_springs":
        bench_two_springs(args.params, min(args.repeats, 3))
        return
    if args.only == "certified":  # issue 9's figures: both cores, one core, the whole command, plain Opti
        import os

        model = compile_file(CONFIG, params=args.params)
        both = bench_certified(model, args.repeats)
        os.environ["TESTBED_WORKERS"] = "1"
        one = bench_certified(compile_file(CONFIG, params=args.params), args.repeats)
        del os.environ["TESTBED_WORKERS"]
        print(f"two workers against one: {one / both:.2f}x faster")
        # the same, with Ipopt's bundled MUMPS in place of testbed's KKT factorization (the
        # solver instances are built on first use, so the NLP cache is emptied first)
        from testbed.optimal import refine

        os.environ["TESTBED_LINEAR_SOLVER"] = "mumps"
        refine._OCPS.clear()
        mumps = bench_certified(compile_file(CONFIG, params=args.params), max(1, args.repeats // 2))
        del os.environ["TESTBED_LINEAR_SOLVER"]
        refine._OCPS.clear()
        print(f"testbed's LDL^T against MUMPS: {mumps / both:.2f}x faster")
        # the same, with CasADi's virtual machine evaluating the interval Functions (no native code)
        from testbed.optimal import native

        print(native.status())
        os.environ["TESTBED_NATIVE"] = "0"
        vm = bench_certified(compile_file(CONFIG, params=args.params), max(1, args.repeats // 2))
        del os.environ["TESTBED_NATIVE"]
        refine._OCPS.clear()
        print(f"native interval Functions against CasADi's virtual machine: {vm / both:.2f}x faster")
        bench_cli(args.repeats)
        obj, it, wall, status = plain_opti(model)
        print(f"plain Opti BRK->SEA t_f = 1 s (cold, defaults): v = {obj:.4f} rad/s, {it} it, {wall:.2f} s, {status}")
        return
    model = compile_file(CONFIG, params=args.params)
    print(f"== testbed OCP benchmark, parameter set {args.params} ==")
    t0 = time.perf_counter()
    bench_certified(model, args.repeats)
    bench_cli(args.repeats)
    b, b_single, b_glob = bench_point(model, make_spec(("BRK", "SEA"), tf=1.0), args.repeats, "BSA BRK->SEA t_f = 1 s")
    s, _, _ = bench_point(model, make_spec(("SEA",), tf=1.0), args.repeats, "SEA t_f = 1 s")
    q0 = math.radians(30)
    bench_point(model, make_spec(("STG", "SEA"), tf_max=0.5, q0=q0), args.repeats, "BSA STG->SEA q0 = 30 deg")
    bench_point(model, make_spec(("SEA",), tf_max=0.5, q0=q0), args.repeats, "SEA q0 = 30 deg")
    full = solve_launch(model, make_spec(("BRK", "SEA"), tf=1.0))
    print(f"solve_launch BRK->SEA t_f=1 (SEA baseline + BSA + simulation): v = {full.objective:.4f}, "
          f"mismatch {100 * full.info['simulation']['mismatch']:.3f} %")
    obj, it, wall, status = plain_opti(model)
    print(f"plain Opti BRK->SEA t_f = 1 s (cold, defaults): v = {obj:.4f} rad/s, {it} it, {wall:.2f} s, {status}")
    bench_two_springs(args.params, min(args.repeats, 3))
    print(f"ratio plain Opti / testbed single solve: {wall / b_single:.1f}x time; "
          f"plain Opti / testbed globalized: {wall / b_glob:.2f}x time, "
          f"objective {obj:.3f} vs {b.objective:.3f} rad/s")
    if not args.quick:
        for ps in dict.fromkeys([args.params, "paper", "calibrated"]):
            t1 = time.perf_counter()
            rep = reproduce(ps)
            print(f"\nreproduce --params {ps}: {time.perf_counter() - t1:.1f} s on 2 workers")
            print(rep.format_table())
            for r in rep.tf + rep.q0:
                print(f"  {r.kind} {'->'.join(r.sequence):<8} " + " ".join(f"{v:.3f}" for v in r.objectives))
    print(f"\nbenchmark total {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
