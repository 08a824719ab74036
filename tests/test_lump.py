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
    from testbed.compiler.library import default_library_path

    text = default_library_path().read_text()
    text += """
  Damper:
    letter: D
    ports: [a^f, a^m]
    parameters:
      J_d: {value: 2.0e-4, unit: kg*m^2, min: 0}
      c: {value: 0.5, unit: N*m*s/rad, min: 0}
    shafts:
      hub: {ports: [a^f, a^m], parts: [J_d], friction: {coulomb: c, viscous: c}}
"""
    path = tmp_path / "lib.yaml"
    path.write_text(text)
    b = build_bodies("M-S-D-L\nL: Link(a = rigid)", library=str(path))
    assert b.bodies[1].parts == ("S.S_o", "S.T_i", "S.T_o", "D.J_d", "L.L")
    assert ("D.c", "D.c") in b.bodies[1].frictions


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
