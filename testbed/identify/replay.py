"""Replay a run's logged commands on the model: switch delays applied, Bouc-Wen
hysteresis if the model has it, and the sensitivities the fit needs.

The commands of a run are piecewise constant on its sample grid (the motor
command held from ``t[k]`` to ``t[k+1]``).  A switch command edge at ``t[k]``
changes the switch's state ``delay_engage`` (or ``delay_release``) seconds
later, at an instant that generally falls inside a sample interval.  Each
interval is therefore integrated in two parts: a fraction ``a`` in the mode
before the event, the impact map ``g`` of the mode after it, and the rest in
that mode (``a = 1`` where nothing happens).  Both parts are fixed-step RK4
(`n_sub` steps per part).  The simulated samples are a continuous,
piecewise-smooth function of the delays, and their derivative with respect to
a delay is the derivative with respect to ``a`` of its events' intervals
divided by the interval length: the delays are fitted like any other
parameter, by forward sensitivities of one CasADi graph (``mapaccum`` over the
grid, ``Function.conditional`` over the modes) without re-tracing.

Two events of one run in the same sample interval are applied together at
the first one's instant (an error of less than one sample in the second);
events within `SIMULTANEOUS` of a sample period of each other are one instant
and one that close to a sample time is on it, so that the schedule does not
depend on the round-off of the time stamps (a shifted time origin, float32).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from testbed.errors import DataError
from testbed.identify.data import Run, channels_of
from testbed.model import CasadiModel

__all__ = ["Event", "Schedule", "schedule", "Replayer", "Replay", "initial_state_of"]


@dataclass(frozen=True)
class Event:
    """A switch changing state: commanded at `command_time`, effective at `time`."""

    switch: str
    engage: bool
    command_time: float
    time: float
    step: int  # the sample interval [t[step], t[step+1]) holding `time`
    delay: str | None  # the parameter that delays it


@dataclass
class Schedule:
    """Per sample interval: mode before and after its event, and the fraction
    of the interval spent before it (1 where there is no event)."""

    mode_old: np.ndarray
    mode_new: np.ndarray
    frac: np.ndarray
    events: list[Event]
    initial_mode: str
    mode_names: list[str]

    def mode_at_samples(self) -> list[str]:
        """The mode the switches are in at each sample time (after its interval's event)."""
        idx = [int(self.mode_old[0])] + [int(m) for m in self.mode_new]
        return [self.mode_names[i] for i in idx]


def _mode_index(model: CasadiModel) -> dict[frozenset, int]:
    return {frozenset(m.engaged): i for i, m in enumerate(model.modes)}


#: effective event times closer than this fraction of the sample period are one instant
SIMULTANEOUS = 1e-3


def _simultaneous(raw: list[tuple], t: np.ndarray) -> list[tuple]:
    """`raw` events sorted by effective time, with times that agree to within
    `SIMULTANEOUS` of the sample period made equal (to the first one's), and a
    time that close to a sample time put on it.

    A clutch engage commanded 23 ms and a brake release 22 ms before one instant
    must act together whatever the time origin: by the round-off of ``t[k] + delay``
    (time stamps shifted by 5 s, float32 ones) they had fallen either in one
    sample interval or in two, and in two the link was caught in BRK for a sample.
    1e-3 of the period (1 us at 1 kHz) is far below what a log resolves and above
    the round-off of float64 and float32 time stamps of the first seconds.
    """
    raw = sorted(raw, key=lambda e: e[0])
    if len(t) < 2 or not raw:
        return raw
    tol = SIMULTANEOUS * float(np.median(np.diff(t)))
    out: list[tuple] = []
    anchor = None
    for te, *rest in raw:
        if anchor is not None and te - anchor <= tol:
            te = anchor
        else:
            j = int(np.searchsorted(t, te))
            if j < len(t) and t[j] - te <= tol:
                te = float(t[j])
            elif j > 0 and te - t[j - 1] <= tol:
                te = float(t[j - 1])
            anchor = te
        out.append((te, *rest))
    return sorted(out, key=lambda e: (e[0], e[1]))  # one instant: in switch order, whatever the round-off


def schedule(model: CasadiModel, run: Run, p: np.ndarray) -> Schedule:
    """Mode schedule of `run` on `model` with the delays in `p`.

    Examples
    --------
    >>> import numpy as np, testbed
    >>> from testbed.identify.data import Run
    >>> m = testbed.compile_text("M-S-B-C-L")
    >>> t = np.arange(101) / 1000.0
    >>> cmd_b = (t < 0.05).astype(int)        # release the brake at 50 ms
    >>> run = Run("x", t, 0 * t, {"B": cmd_b, "C": np.ones(101, int)}, {}, 1000.0)
    >>> s = schedule(m, run, m.p0())
    >>> s.initial_mode, [(e.switch, e.engage, round(e.time, 4)) for e in s.events]
    ('BRK', [('B', False, 0.072)])
    """
    missing = [sw.name for sw in model.switches if sw.name not in run.commands]
    if missing:
        raise DataError(f"{run.path}: no command for switch(es) {', '.join(missing)} of the model")
    val = dict(zip(model.param_names, p))
    index = _mode_index(model)
    names = model.mode_names
    t = run.t
    n = run.n
    state = {sw.name: bool(run.commands[sw.name][0]) for sw in model.switches}
    first = index[frozenset(k for k, v in state.items() if v)]
    raw = []
    for sw in model.switches:
        c = run.commands[sw.name]
        for k in np.nonzero(np.diff(c))[0] + 1:
            on = bool(c[k])
            pname = sw.delay_engage if on else sw.delay_release
            d = float(val[pname]) if pname else 0.0
            raw.append((float(t[k]) + d, sw.name, on, float(t[k]), pname))
    raw = _simultaneous(raw, t)
    mode_old = np.empty(n - 1, dtype=int)
    mode_new = np.empty(n - 1, dtype=int)
    frac = np.ones(n - 1)
    events: list[Event] = []
    current = first
    j = 0
    for k in range(n - 1):
        mode_old[k] = current
        while j < len(raw) and raw[j][0] < t[k]:  # before the grid (cannot happen for t >= t[0]) -- skip
            j += 1
        in_step = []
        while j < len(raw) and raw[j][0] < t[k + 1]:
            in_step.append(raw[j])
            j += 1
        for te, sw, on, tc, pname in in_step:
            state[sw] = on
            events.append(Event(sw, on, tc, te, k, pname))
        if in_step:
            frac[k] = (in_step[0][0] - t[k]) / (t[k + 1] - t[k])
            current = index[frozenset(s for s, v in state.items() if v)]
        mode_new[k] = current
    return Schedule(mode_old, mode_new, frac, events, names[first], names)


def initial_state_of(model: CasadiModel, run: Run) -> np.ndarray:
    """x(t0) from the first sample: measured angles and velocities where logged,
    a spring's output angle from ``phi_<s>`` if only that is logged, else 0
    (rest); Bouc-Wen states 0."""
    x = np.zeros(model.nx)
    names = model.state_names
    for i, name in enumerate(names):
        if name in run.measured:
            x[i] = run.measured[name][0]
    coord = {b.name: b.coordinate for b in model.bodies}
    for s in model.springs:
        key = f"phi_{s.name}"
        out = coord[s.output_body]
        if key in run.measured and out not in run.measured and out in names:
            x[names.index(out)] = x[names.index(coord[s.input_body])] - run.measured[key][0]
    return x


def _rk4_sx(f: ca.Function, x, u, p, h, n_sub: int):
    dt = h / n_sub
    xk = x
    for _ in range(n_sub):
        k1 = f(xk, u, p)
        k2 = f(xk + dt / 2 * k1, u, p)
        k3 = f(xk + dt / 2 * k2, u, p)
        k4 = f(xk + dt * k3, u, p)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return xk


def _rk4(f: ca.Function, nx: int, n_sub: int) -> ca.Function:
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", f.size1_in(1))
    p = ca.SX.sym("p", f.size1_in(2))
    h = ca.SX.sym("h")
    return ca.Function("rk4", [x, u, p, h], [_rk4_sx(f, x, u, p, h, n_sub)])


@dataclass
class Replay:
    """A replayed run: the schedule, the simulated states at the sample times
    and the simulated channels (same names as `Run.measured`)."""

    t: np.ndarray
    x: np.ndarray  # (n, nx)
    channels: dict[str, np.ndarray]
    schedule: Schedule


class Replayer:
    """Replays runs on one model; builds each CasADi graph once per run length.

    Examples
    --------
    >>> import numpy as np, testbed
    >>> from testbed.identify.data import Run
    >>> m = testbed.compile_text("M-S-B-C-L", params="calibrated")
    >>> t = np.arange(201) / 1000.0
    >>> run = Run("x", t, 0 * t + 1.0, {"B": 0 * t.astype(int), "C": 1 + 0 * t.astype(int)}, {"q": 0 * t}, 1000.0)
    >>> rep = Replayer(m).replay(run, m.p0())
    >>> rep.x.shape, round(float(rep.x[-1, 0]), 6)      # theta follows u = 1 rad/s
    ((201, 5), 0.2)
    """

    def __init__(self, model: CasadiModel, n_sub: int = 2):
        self.model = model
        self.n_sub = n_sub
        nx, nm = model.nx, len(model.modes)
        rks = [_rk4(model.f(m.name), nx, n_sub) for m in model.modes]
        gs = [model.g(m.name) for m in model.modes]
        RK = ca.Function.conditional("rk_mode", rks, rks[0])
        G = ca.Function.conditional("g_mode", gs, gs[0])
        x = ca.MX.sym("x", nx)
        u = ca.MX.sym("u", model.nu)
        p = ca.MX.sym("p", model.n_params)
        h = ca.MX.sym("h")
        a = ca.MX.sym("a")
        mo = ca.MX.sym("mo")
        mn = ca.MX.sym("mn")
        x1 = RK(mo, x, u, p, a * h)
        x2 = G(mn, x1, p)
        x3 = RK(mn, x2, u, p, (1 - a) * h)
        self._step = ca.Function("step", [x, u, p, h, a, mo, mn], [x3])
        self._nmodes = nm
        self._cache: dict = {}
        chans = channels_of(model)
        xs = ca.SX.sym("x", nx)
        us = ca.SX.sym("u", model.nu)
        ps = ca.SX.sym("p", model.n_params)
        out = model.functions["outputs"](xs, us, ps)
        ns = len(model.springs)
        outputs = {}
        for i, name in enumerate(model.state_names):
            if name in chans:
                outputs[name] = xs[i]
        for k, s in enumerate(model.springs):
            outputs[f"phi_{s.name}"] = out[0][k] if ns > 1 else out[0]
            outputs[f"tau_s_{s.name}"] = out[1][k] if ns > 1 else out[1]
        self._outputs = outputs
        self._xs, self._us, self._ps = xs, us, ps

    def _graph(self, n: int, channels: tuple[str, ...]) -> ca.Function:
        key = (n, channels)
        if key not in self._cache:
            model = self.model
            ych = ca.Function("y", [self._xs, self._us, self._ps],
                              [ca.vertcat(*[self._outputs[c] for c in channels])])
            x0 = ca.MX.sym("x0", model.nx)
            p = ca.MX.sym("p", model.n_params)
            U = ca.MX.sym("U", model.nu, n - 1)
            H = ca.MX.sym("H", 1, n - 1)
            A = ca.MX.sym("A", 1, n - 1)
            MO = ca.MX.sym("MO", 1, n - 1)
            MN = ca.MX.sym("MN", 1, n - 1)
            sim = self._step.mapaccum("sim", n - 1)
            X = sim(x0, U, ca.repmat(p, 1, n - 1), H, A, MO, MN)
            Xall = ca.horzcat(x0, X)
            Uall = ca.horzcat(U, U[:, -1])
            Y = ych.map(n)(Xall, Uall, ca.repmat(p, 1, n))
            self._cache[key] = ca.Function("replay", [x0, p, U, H, A, MO, MN], [Xall, Y],
                                           ["x0", "p", "U", "H", "A", "MO", "MN"], ["X", "Y"])
        return self._cache[key]

    def _sens_graph(self, n: int, channels: tuple[str, ...], nd: int) -> ca.Function:
        """(x0, S0, p, P, U, H, A, DA, MO, MN) -> (Y, dY): the replay with `nd` forward
        sensitivity directions propagated step by step (S_{k+1} = dstep/dx S_k + dstep/dp P
        + dstep/da da_k), every derivative an SX expression inside the mode's own
        function -- several times cheaper than CasADi's forward mode over the MX graph."""
        key = ("sens", n, channels, nd)
        if key in self._cache:
            return self._cache[key]
        model = self.model
        nx, npar, nu = model.nx, model.n_params, model.nu
        x = ca.SX.sym("x", nx)
        S = ca.SX.sym("S", nx, nd)
        u = ca.SX.sym("u", nu)
        p = ca.SX.sym("p", npar)
        P = ca.SX.sym("P", npar, nd)
        h = ca.SX.sym("h")
        dh = ca.SX.sym("dh", 1, nd)
        rks, gs = [], []
        for m in model.modes:
            f = model.f(m.name)
            xn = _rk4_sx(f, x, u, p, h, self.n_sub)
            Sn = ca.jtimes(xn, ca.vertcat(x, p, h), ca.vertcat(S, P, dh))
            rks.append(ca.Function(f"rks_{m.name}", [x, S, u, p, P, h, dh], [xn, Sn]))
            g = model.g(m.name)(x, p)
            gs.append(ca.Function(f"gs_{m.name}", [x, S, p, P], [g, ca.jtimes(g, ca.vertcat(x, p), ca.vertcat(S, P))]))
        RKS = ca.Function.conditional("rks_mode", rks, rks[0])
        GS = ca.Function.conditional("gs_mode", gs, gs[0])
        xm = ca.MX.sym("x", nx)
        Sm = ca.MX.sym("S", nx, nd)
        um = ca.MX.sym("u", nu)
        pm = ca.MX.sym("p", npar)
        Pm = ca.MX.sym("P", npar, nd)
        hm = ca.MX.sym("h")
        am = ca.MX.sym("a")
        dam = ca.MX.sym("da", 1, nd)
        mo = ca.MX.sym("mo")
        mn = ca.MX.sym("mn")
        x1, S1 = RKS(mo, xm, Sm, um, pm, Pm, am * hm, dam * hm)
        x2, S2 = GS(mn, x1, S1, pm, Pm)
        x3, S3 = RKS(mn, x2, S2, um, pm, Pm, (1 - am) * hm, -dam * hm)
        step = ca.Function("step_s", [xm, Sm, um, pm, Pm, hm, am, dam, mo, mn], [x3, S3])
        sim = step.mapaccum("sim_s", n - 1, 2)
        y = ca.vertcat(*[self._outputs[c] for c in channels])
        xs, us, ps = self._xs, self._us, self._ps
        Ss = ca.SX.sym("S", nx, nd)
        Ps = ca.SX.sym("P", npar, nd)
        ych = ca.Function("ys", [xs, Ss, us, ps, Ps], [y, ca.jtimes(y, ca.vertcat(xs, ps), ca.vertcat(Ss, Ps))])
        x0 = ca.MX.sym("x0", nx)
        S0 = ca.MX.sym("S0", nx, nd)
        p0 = ca.MX.sym("p", npar)
        P0 = ca.MX.sym("P", npar, nd)
        U = ca.MX.sym("U", nu, n - 1)
        H = ca.MX.sym("H", 1, n - 1)
        A = ca.MX.sym("A", 1, n - 1)
        DA = ca.MX.sym("DA", 1, nd * (n - 1))
        MO = ca.MX.sym("MO", 1, n - 1)
        MN = ca.MX.sym("MN", 1, n - 1)
        X, SX_ = sim(x0, S0, U, ca.repmat(p0, 1, n - 1), ca.repmat(P0, 1, n - 1), H, A, DA, MO, MN)
        Y, dY = ych.map(n)(ca.horzcat(x0, X), ca.horzcat(S0, SX_), ca.horzcat(U, U[:, -1]),
                            ca.repmat(p0, 1, n), ca.repmat(P0, 1, n))
        F = ca.Function("replay_s", [x0, S0, p0, P0, U, H, A, DA, MO, MN], [Y, dY])
        self._cache[key] = F
        return F

    def _inputs(self, run: Run, p: np.ndarray, sched: Schedule, x0: np.ndarray) -> list:
        g0 = np.array(self.model.g(sched.initial_mode)(x0, p)).ravel()
        U = np.atleast_2d(run.u[:-1]).reshape(self.model.nu, -1)
        H = np.diff(run.t)[None, :]
        return [g0, p, U, H, sched.frac[None, :], sched.mode_old[None, :].astype(float),
                sched.mode_new[None, :].astype(float)]

    def replay(self, run: Run, p: np.ndarray, x0: np.ndarray | None = None,
               channels: tuple[str, ...] | None = None) -> Replay:
        """Simulate `run`'s commands with parameters `p` (delays included)."""
        p = np.asarray(p, dtype=float)
        sched = schedule(self.model, run, p)
        x0 = initial_state_of(self.model, run) if x0 is None else np.asarray(x0, dtype=float)
        chans = tuple(channels) if channels is not None else tuple(self._outputs)
        for c in chans:
            if c not in self._outputs:
                raise DataError(f"{run.path}: channel {c!r} is not an output of the model")
        F = self._graph(run.n, chans)
        X, Y = F(*self._inputs(run, p, sched, x0))
        X, Y = np.array(X), np.array(Y).reshape(len(chans), -1)
        return Replay(run.t, X.T, {c: Y[i] for i, c in enumerate(chans)}, sched)

    def sensitivities(self, run: Run, p: np.ndarray, names: list[str], channels: tuple[str, ...],
                      x0: np.ndarray | None = None, x0_free: tuple[int, ...] = ()
                      ) -> tuple[np.ndarray, np.ndarray, Schedule]:
        """Simulated channels Y (n_ch, n) and dY/d(names, x0[x0_free]) (n_ch, n, len(names) + len(x0_free)).

        A delay parameter acts through the instants of its events; any other
        parameter through p; `x0_free` are entries of the initial state (angles:
        the reset map does not move them).  Forward sensitivities, one direction
        per name, per free initial angle and per event."""
        model = self.model
        p = np.asarray(p, dtype=float)
        sched = schedule(model, run, p)
        x0 = initial_state_of(model, run) if x0 is None else np.asarray(x0, dtype=float)
        inputs = self._inputs(run, p, sched, x0)
        delay_names = {n for sw in model.switches for n in (sw.delay_engage, sw.delay_release) if n}
        pidx = {n: i for i, n in enumerate(model.param_names)}
        plain = [n for n in names if n not in delay_names]
        nfree = len(x0_free)
        dirs_p = np.zeros((model.n_params, len(plain) + len(sched.events) + nfree))
        dirs_x = np.zeros((model.nx, dirs_p.shape[1]))
        for j, i in enumerate(x0_free):
            dirs_x[i, len(plain) + len(sched.events) + j] = 1.0
        dirs_a = np.zeros((1, (run.n - 1) * dirs_p.shape[1]))
        for j, n in enumerate(plain):
            dirs_p[pidx[n], j] = 1.0
        H = inputs[3].ravel()
        for e_i, ev in enumerate(sched.events):
            col = len(plain) + e_i
            dirs_a[0, col * (run.n - 1) + ev.step] = 1.0 / H[ev.step]
        nd = dirs_p.shape[1]
        # the initial state depends on p through g(initial mode) only for inconsistent starts; ignore that
        g0, _, U, Hs, A, MO, MN = inputs
        # DA: per step a block of nd seeds (step-major), 1/h at an event's step in its direction
        DA = dirs_a.reshape(nd, run.n - 1).T.reshape(1, -1)
        Fs = self._sens_graph(run.n, channels, nd)
        Y, dYm = Fs(g0, dirs_x, p, dirs_p, U, Hs, A, DA, MO, MN)
        dY = np.array(dYm).reshape(len(channels), run.n, nd)
        # an event moving through a sample interval boundary: one interval later its fraction
        # restarts at 0, so the one-sided derivative (moving later) is the one taken here
        J = np.zeros((len(channels), run.n, len(names) + nfree))
        for j in range(nfree):
            J[:, :, len(names) + j] = dY[:, :, len(plain) + len(sched.events) + j]
        for j, n in enumerate(names):
            if n in plain:
                J[:, :, j] = dY[:, :, plain.index(n)]
            else:
                for e_i, ev in enumerate(sched.events):
                    if ev.delay == n:
                        J[:, :, j] += dY[:, :, len(plain) + e_i]
        Yn = np.array(Y).reshape(len(channels), -1)
        return Yn, J, sched
