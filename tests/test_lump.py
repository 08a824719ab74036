"""Stages 2-3: assembly and lumping (Tab. II)."""

import pytest

from testbed.compiler import build_bodies

# Tab. II of the paper, typed in from the table (not from the library file)
TAB2 = {"M": 3.7e-7, "S_i": 5.3e-4, "S_o": 5.8e-3, "T_i": 6.4e-4, "T_o": 1.4e-4, "B": 7.0e-4, "C_i": 1.0e-3, "L": 5.2e-1}


def test_bsa_bodies_are_tab2():
    b = build_bodies("M-S-B-C-L")
    assert [body.name for body in b.bodies] == ["m", "s", "l"]
    assert [body.coordinate for body in b.bodies] == ["theta", "psi", "q"]
    assert b.bodies[0].parts == ("M.M", "S.S_i")
    assert b.bodies[1].parts == ("S.S_o", "S.T_i", "S.T_o", "B.B", "C.C_i")
    assert b.bodies[2].parts == ("L.L",)
    assert b.bodies[0].inertia_value == pytest.approx(TAB2["M"] + TAB2["S_i"], rel=1e-12)
    assert b.bodies[1].inertia_value == pytest.approx(TAB2["S_o"] + TAB2["T_i"] + TAB2["T_o"] + TAB2["B"] + TAB2["C_i"], rel=1e-12)
    assert b.bodies[2].inertia_value == pytest.approx(TAB2["L"], rel=1e-12)
    # friction belongs to the shaft it acts on: spring output and link
    assert b.bodies[1].frictions == (("S.tau_C", "S.d"),)
    assert b.bodies[2].frictions == (("L.tau_C", "L.d"),)
    assert b.bodies[2].gravities == (("L.L_m", "L.L_cm"),)
    assert [(s.name, s.input, s.output) for s in b.springs] == [("S", 0, 1)]
    assert [(s.name, s.kind, s.bodies) for s in b.switches] == [("B", "brake", (1,)), ("C", "clutch", (1, 2))]


def test_calibrated_set_changes_only_the_link():
    paper, cal = build_bodies("M-S-B-C-L"), build_bodies("M-S-B-C-L", params="calibrated")
    assert cal.bodies[2].inertia_value == pytest.approx(5.2e-2)
    assert cal.bodies[1].inertia_value == paper.bodies[1].inertia_value
    changed = [p.name for p, q in zip(paper.parameters, cal.parameters) if p.value != q.value]
    assert changed == ["L.L"]


def test_sea_lumps_spring_output_with_link():
    b = build_bodies("M-S-L\nL: Link(a = rigid)")
    assert [body.parts for body in b.bodies] == [("M.M", "S.S_i"), ("S.S_o", "S.T_i", "S.T_o", "L.L")]
    assert b.switches == ()


def test_repeated_letters_are_numbered_and_overridable():
    b = build_bodies("M-S-B-C-S-L\nS2: Spring(input = b, K = 30 N*m/rad)\nL: Link(a = rigid)")
    assert [s.name for s in b.springs] == ["S1", "S2"]
    values = {p.name: p.value for p in b.parameters}
    assert values["S1.K"] == 15.0 and values["S2.K"] == 30.0
    assert [body.name for body in b.bodies] == ["m", "s", "r", "l"]


def test_units_are_converted():
    b = build_bodies("M-S-L\nS: Spring(K = 0.2618 N*m/deg, phi_max = 10 deg)\nL: Link(a = rigid, L = 520 g*m^2)")
    values = {p.name: p.value for p in b.parameters}
    assert values["S.K"] == pytest.approx(0.2618 * 180 / 3.141592653589793, rel=1e-9)
    assert values["S.phi_max"] == pytest.approx(0.17453292519943295)
    assert values["L.L"] == pytest.approx(0.52)


def test_explicit_wiring_equals_chain_rule():
    chain = build_bodies("M-S-B-C-L")
    wired = build_bodies(
        "M: Motor()\nS: Spring()\nB: Brake()\nC: Clutch()\nL: Link()\n"
        "connect M.a -> S.a\nconnect S.a -> B.a\nconnect B.a -> C.a\nconnect C.a -> L.a\nconnect C.b -> L.b\n"
    )
    assert [b.parts for b in wired.bodies] == [b.parts for b in chain.bodies]
    assert [(s.kind, s.bodies) for s in wired.switches] == [(s.kind, s.bodies) for s in chain.switches]


def test_typed_join_only_joins_that_letter():
    # -b- leaves C.a^m -> L.a^f open: the link bearing is simply not connected
    b = build_bodies("M-S-B-C -b- L")
    assert [body.parts for body in b.bodies][2] == ("L.L",)


def test_new_module_type_needs_only_yaml(tmp_path):
    """A user's YAML with one new type, laid over the shipped library: no copy, no Python."""
    path = tmp_path / "lib.yaml"
    path.write_text("""
modules:
  Flywheel:
    letter: W
    ports: [a^f, a^m]
    parameters:
      J_w: {value: 2.0e-4, unit: kg*m^2, min: 0}
      c: {value: 0.5, unit: N*m*s/rad, min: 0}
    shafts:
      hub: {ports: [a^f, a^m], parts: [J_w], friction: {viscous: c}}
""")
    b = build_bodies("M-S-W-L\nL: Link(a = rigid)", libraries=[str(path)])
    assert b.bodies[1].parts == ("S.S_o", "S.T_i", "S.T_o", "W.J_w", "L.L")
    assert (None, "W.c") in b.bodies[1].frictions  # viscous friction alone: no Coulomb part


def test_lumping_collects_every_diagnostic_sorted_by_position():
    """Two clutches that act on nothing: both reported (a MultipleErrors), in source order."""
    from testbed.errors import AssemblyError, MultipleErrors

    with pytest.raises(MultipleErrors) as info:
        build_bodies("M-S-C-B-S-C-B-L")
    errs = info.value.errors
    assert [type(e) for e in errs] == [AssemblyError, AssemblyError]
    assert [(e.pos.line, e.pos.column) for e in errs] == [(1, 5), (1, 11)]
    assert "clutch C1 acts on nothing" in errs[0].message and "clutch C2 acts on nothing" in errs[1].message
    assert (info.value.pos, info.value.message) == (errs[0].pos, errs[0].message)


def test_cli_prints_every_collected_diagnostic(tmp_path, capsys):
    from testbed.cli import main

    path = tmp_path / "two.tb"
    path.write_text("M-S-C-C-S-C-C-L\n")
    assert main(["compile", str(path)]) == 2
    err = capsys.readouterr().err
    heads = [line for line in err.splitlines() if ": error: " in line]
    assert [h.split(": error: ")[0] for h in heads] == [f"{path}:1:5", f"{path}:1:7", f"{path}:1:11"]
    assert "Traceback" not in err


# --- a user's library (--library) and the damper ---------------------------------------

EXAMPLES = __import__("pathlib").Path(__file__).resolve().parent.parent / "examples"
DAMPERS = EXAMPLES / "damper_library.yaml"


def test_layer_replaces_a_shipped_type_by_name(tmp_path):
    from testbed.compiler.library import default_library_path, load_library

    import yaml

    link = yaml.safe_load(default_library_path().read_text())["modules"]["Link"]
    link["parameters"]["L"]["value"] = 0.1
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump({"modules": {"Link": link}}))
    lib = load_library(layers=[path])
    assert lib.modules["Link"].parameters["L"].value == 0.1
    assert set(lib.modules) == set(load_library().modules)  # nothing else changed
    assert load_library().modules["Link"].parameters["L"].value == pytest.approx(0.52)  # shipped one untouched


@pytest.mark.parametrize("text, message", [
    ("modules:\n  Foo: {letter: S, ports: [a^f]}\n", "letter S is already used by Spring"),
    ("modules:\n  Foo: {letter: F, ports: [a^f], shafts: {h: {ports: [a^f], parts: [J]}}}\n",
     "module Foo: shaft h part refers to unknown parameter 'J'"),
    ("modules:\n  Foo: {letter: F, ports: [a^f], colour: red}\n", "module Foo: unknown key 'colour'"),
    ("modules:\n  Foo: {letter: F, ports: [a^f, a^m], parameters: {c: {value: 1, unit: N*m*s/rad}},\n"
     "        shafts: {h: {ports: [a^f, a^m], parts: [], friction: {}}}}\n", "friction needs coulomb, viscous or both"),
    ("modules: {}\n", "a library layer needs 'modules'"),
    ("modules: [\n", "invalid YAML"),
])
def test_layer_problems_name_the_users_file(tmp_path, capsys, text, message):
    from testbed.cli import main

    path = tmp_path / "mine.yaml"
    path.write_text(text)
    code = main(["compile", str(EXAMPLES / "damped_sea.tb"), "--library", str(path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert str(path) in err and message in err, err
    assert "Traceback" not in err and "internal error" not in err


def test_missing_library_file(capsys, tmp_path):
    from testbed.cli import main

    code = main(["compile", str(EXAMPLES / "damped_sea.tb"), "--library", str(tmp_path / "none.yaml")])
    err = capsys.readouterr().err
    assert code == 2 and "cannot read library file" in err and "none.yaml" in err


def test_damper_needs_the_users_library(capsys):
    from testbed.cli import main

    code = main(["compile", str(EXAMPLES / "damped_sea.tb")])
    assert code == 2 and "D" in capsys.readouterr().err


def _damped(text: str):
    from testbed import compile_text

    return compile_text(text, "<t>", params="calibrated", libraries=[DAMPERS])


def test_damper_equations_match_a_hand_derivation():
    """M-S-D-R-L: J_s psi'' = K(theta-psi) - tau_C,S tanh(psi'/eps) - d_S psi' - c (psi' - q'),
    J_l q'' = c (psi' - q') - c_R q' - tau_C,L tanh(q'/eps) - d_L q' - m g l sin q."""
    import numpy as np

    m = _damped((EXAMPLES / "damped_sea.tb").read_text())
    v = dict(zip(m.param_names, m.p0()))
    assert v["D.c"] == 2.0  # the .tb's override
    Js = v["S.S_o"] + v["S.T_i"] + v["S.T_o"] + v["D.D_i"]
    Jl = v["D.D_o"] + v["R.J_r"] + v["L.L"]
    rng = np.random.default_rng(7)
    for _ in range(20):
        theta, psi, q, psid, qd = rng.normal(size=5)
        u = rng.normal()
        eps, c = v["model.eps"], v["D.c"]
        acc_s = (v["S.K"] * (theta - psi) - v["S.tau_C"] * np.tanh(psid / eps) - v["S.d"] * psid
                 - c * (psid - qd)) / Js
        acc_l = (c * (psid - qd) - v["R.c"] * qd - v["L.tau_C"] * np.tanh(qd / eps) - v["L.d"] * qd
                 - v["L.L_m"] * v["model.g"] * v["L.L_cm"] * np.sin(q)) / Jl
        f = np.array(m.f("SEA")([theta, psi, q, psid, qd], u, m.p0())).ravel()
        np.testing.assert_allclose(f, [u, psid, qd, acc_s, acc_l], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("text", [
    "M-S-D-R-L\nL: Link(a = rigid)",                                      # damper between free bodies
    "M-D-S-L\nL: Link(a = rigid)",                                        # damper on the velocity-source motor
    "M-D-S-L\nM: Motor(source = torque)\nL: Link(a = rigid)",             # ... on the torque-source motor
    "M-S-D-B-C-L",                                                        # with a brake and a clutch
])
def test_damper_power_balance(text):
    """Along f, d(E_kin + E_pot)/dt = P_motor - P_friction exactly (the energy audit's premise)."""
    import numpy as np

    m = _damped(text)
    p = m.p0()
    out, power = m.functions["outputs"], m.functions["power"]
    ns = len(m.springs)

    def energy(x, u):
        y = np.array(out(x, u, p)).ravel()
        return y[2 * ns] + y[2 * ns + 1]

    rng = np.random.default_rng(11)
    for mode in m.modes:
        if mode.constraint_matrix:  # keep to free modes: the constraint forces do no work anyway
            continue
        for _ in range(5):
            x, u = rng.normal(size=m.nx) * 0.5, rng.normal()
            f = np.array(m.f(mode.name)(x, u, p)).ravel()
            h = 1e-6
            dE = (energy(x + h * f, u) - energy(x - h * f, u)) / (2 * h)
            P = np.array(power(x, u, p)).ravel()
            assert dE == pytest.approx(P[0] - P[1], rel=1e-5, abs=1e-8), (text, mode.name)



# --- the torque-source motor: Tab. II's rotor-side M reflected through the gear -----------


def test_torque_source_motor_inertia_is_reflected_through_the_gear():
    """DEC of the clutched SEA: the motor body alone, J_m theta'' = tau_m, J_m = M gear^2 + C_i."""
    import numpy as np

    from conftest import CONFIGS
    from testbed import compile_file

    m = compile_file(CONFIGS / "clutched_sea.tb")
    v = dict(zip(m.param_names, m.p0()))
    assert v["M.M"] == pytest.approx(3.7e-7) and v["M.gear"] == 108  # Tab. II as printed
    J_m = v["M.M"] * v["M.gear"] ** 2 + v["C.C_i"]
    assert m.bodies[0].inertia == pytest.approx(J_m) and v["M.M"] * 108 ** 2 == pytest.approx(4.3157e-3, rel=1e-4)
    assert m.bodies[0].inertia_expr == "M.M*M.gear^2 + C.C_i"
    i_acc = m.state_names.index("theta_dot")  # xdot[i] is d/dt of x[i]: theta's acceleration
    rng = np.random.default_rng(5)
    for gear in (108.0, 50.0):  # the ratio is a parameter: a sweep needs no recompile
        p = m.p0(**{"M.gear": gear})
        J = v["M.M"] * gear ** 2 + v["C.C_i"]
        for _ in range(5):
            x, u = rng.normal(size=m.nx), rng.normal()
            xdot = np.array(m.f("DEC")(x, u, p)).ravel()
            assert xdot[i_acc] == pytest.approx(u / J, rel=1e-10)


def test_velocity_source_motor_body_is_tab_ii_as_printed():
    from conftest import CONFIGS
    from testbed import compile_file

    m = compile_file(CONFIGS / "bsa.tb")
    assert m.bodies[0].inertia_expr == "M.M + S.S_i"  # unused by the dynamics (u = theta_dot)
