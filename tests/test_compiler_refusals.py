"""What the compiler must refuse (or read right) that it once took silently: library values in
other units than SI, a declaration whose type is not its chain letter's, a link with a negative
inertia about its centre of mass, two links, arm options given twice, a byte-order mark, a mode
name testbed already uses, a switch listed twice in a mode."""

from __future__ import annotations

import math

import pytest
import yaml

from testbed.cli import main
from testbed.compiler import compile_file, compile_full, compile_text
from testbed.compiler.library import default_library_path, load_library, parse_library
from testbed.errors import (AssemblyError, InvalidValueError, LibraryError, MechanicsError, MultipleErrors,
                            PortMismatchError, TestbedError)

SHIPPED = load_library()
BASE_J_S = sum(SHIPPED.modules[m].parameters[p].value for m, p in
               (("Spring", "S_o"), ("Spring", "T_i"), ("Spring", "T_o"), ("Brake", "B")))

DAMPER = """\
modules:
  Damper:
    letter: D
    ports: [a^f, a^m]
    parameters:
      D_i: {{value: {value}, unit: {unit}, min: 0}}
      c:   {{value: 0.5, unit: N*m*s/rad, min: 0}}
    shafts:
      input:  {{ports: [a^f], parts: [D_i]}}
      output: {{ports: [a^m]}}
    dampers:
      - {{between: [input, output], damping: c}}
"""

BRAKE = """\
modules:
  Brake:
    letter: B
    ports: [a^f, a^m]
    parameters:
      B: {{value: 7.0e-4, unit: {unit}, min: 0}}
      delay_engage: {{value: 22, unit: {delay}, min: 0}}
    shafts:
      hub: {{ports: [a^f, a^m], parts: [B]}}
    switches:
      - {{kind: brake, shaft: hub, delay: delay_engage}}
"""


def layer(tmp_path, text, name="lib.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def failure(text, cls=TestbedError, path="c.tb", **kw):
    with pytest.raises(cls) as info:
        compile_text(text, path, **kw)
    return info.value


def at(err):
    return err.pos.line, err.pos.column


def param(model, name):
    return next(p for p in model.parameters if p.name == name)


def body(model, name):
    return next(b for b in model.bodies if b.name == name)


# --- 1. library values are SI in the model; a unit of the wrong dimension is refused ---------

def test_a_library_inertia_in_g_cm2_is_summed_in_kg_m2(tmp_path):
    lib = layer(tmp_path, DAMPER.format(value=2.0, unit="g*cm^2"))
    model = compile_text("M-S-B-D-C-L", libraries=[lib])
    assert (param(model, "D.D_i").value, param(model, "D.D_i").unit) == (pytest.approx(2e-7, rel=1e-12), "kg*m^2")
    assert body(model, "s").inertia == pytest.approx(BASE_J_S + 2e-7, rel=1e-12)  # was BASE_J_S + 2.0


def test_an_override_of_a_g_cm2_parameter_is_kept_in_kg_m2(tmp_path):
    lib = layer(tmp_path, DAMPER.format(value=2.0, unit="g*cm^2"))
    model = compile_text("M-S-B-D-C-L\nD: Damper(D_i = 3e-7 kg*m^2)", libraries=[lib])
    assert param(model, "D.D_i").value == pytest.approx(3e-7, rel=1e-12)  # was 3.0 (converted to g*cm^2)
    assert body(model, "s").inertia == pytest.approx(BASE_J_S + 3e-7, rel=1e-12)
    model = compile_text("M-S-B-D-C-L\nD: Damper(D_i = 4 g*cm^2)", libraries=[lib])
    assert param(model, "D.D_i").value == pytest.approx(4e-7, rel=1e-12)


def test_a_parameter_set_value_of_a_g_cm2_parameter_is_si(tmp_path):
    lib = layer(tmp_path, DAMPER.format(value=2.0, unit="g*cm^2"))
    params = layer(tmp_path, "modules: {Damper: {D_i: 5 g*cm^2}}", "set.yaml")
    model = compile_text("M-S-B-D-C-L", params=params, libraries=[lib])
    assert param(model, "D.D_i").value == pytest.approx(5e-7, rel=1e-12)


def test_a_delay_in_ms_is_held_in_seconds(tmp_path):
    lib = layer(tmp_path, BRAKE.format(unit="kg*m^2", delay="ms"))
    model = compile_text("M-S-B-C-L", libraries=[lib])
    delay = param(model, "B.delay_engage")
    assert (delay.value, delay.unit) == (pytest.approx(0.022, rel=1e-12), "s")  # was 22 ms, read as 22 s
    assert model.switches[0].delay_engage == "B.delay_engage"
    model = compile_text("M-S-B-C-L\nB: Brake(delay_engage = 10 ms)", libraries=[lib])
    assert param(model, "B.delay_engage").value == pytest.approx(0.010, rel=1e-12)


def test_library_bounds_are_converted_with_the_value(tmp_path):
    text = BRAKE.format(unit="kg*m^2", delay="ms").replace("{value: 22, unit: ms, min: 0}",
                                                            "{value: 22, unit: ms, min: 5}")
    lib = layer(tmp_path, text)
    err = failure("M-S-B-C-L\nB: Brake(delay_engage = 3 ms)", InvalidValueError, libraries=[lib])
    assert "must be >= 0.005 s" in err.message and at(err) == (2, 25), err.render()


@pytest.mark.parametrize("unit, delay, key, what", [
    ("N*m/rad", "s", "module Brake.parameters.B", "is not an inertia"),  # a shaft part
    ("kg*m^2", "kg", "module Brake.parameters.delay_engage", "is not a time"),  # a switch delay
])
def test_a_library_unit_of_the_wrong_dimension_is_refused_naming_file_and_key(tmp_path, unit, delay, key, what):
    lib = layer(tmp_path, BRAKE.format(unit=unit, delay=delay), "d3b_lib.yaml")
    err = failure("M-S-B-C-L", LibraryError, libraries=[lib])
    assert err.message.startswith(lib + ": " + key) and what in err.message, err.message


def test_a_stiffness_without_its_angle_is_refused_in_the_library():
    data = yaml.safe_load(default_library_path().read_text())
    data["modules"]["Spring"]["parameters"]["K"]["unit"] = "N*m"  # pint alone would take it (rad = 1)
    with pytest.raises(LibraryError) as info:
        parse_library(yaml.safe_dump(data), "lib.yaml")
    assert info.value.message.startswith("lib.yaml: module Spring.parameters.K") \
        and "is not a torque per angle" in info.value.message and "N*m/rad" in info.value.message


def test_nm_in_a_library_unit_is_refused_with_the_fix(tmp_path):
    lib = layer(tmp_path, DAMPER.format(value=2.0, unit="g*cm^2").replace("unit: N*m*s/rad", "unit: Nm*s/rad"))
    with pytest.raises(LibraryError) as info:
        load_library(layers=[lib])
    assert info.value.message == (f"{lib}: module Damper.parameters.c: unit 'Nm*s/rad': 'Nm' is not newton-metre; "
                                  f"did you mean N*m*s/rad?")


def test_a_parameter_no_element_uses_is_held_in_the_si_unit_of_its_dimension(tmp_path):
    text = DAMPER.format(value=2.0, unit="kg*m^2").replace("      c:", "      r: {value: 5, unit: mm}\n      c:")
    spec = load_library(layers=[layer(tmp_path, text)]).modules["Damper"].parameters["r"]
    assert (spec.value, spec.unit) == (pytest.approx(0.005, rel=1e-12), "m")


def test_the_cli_shows_a_library_unit_error_without_a_traceback(tmp_path, capsys):
    lib = layer(tmp_path, BRAKE.format(unit="N*m/rad", delay="s"))
    tb = tmp_path / "c.tb"
    tb.write_text("M-S-B-C-L\n")
    assert main(["compile", str(tb), "--library", lib]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "Brake.parameters.B" in err and "kg*m^2" in err


def test_the_shipped_library_keeps_its_units_and_values():
    data = yaml.safe_load(default_library_path().read_text())
    for mname, mdata in data["modules"].items():
        for pname, pdata in mdata["parameters"].items():
            spec = SHIPPED.modules[mname].parameters[pname]
            assert (spec.value, spec.unit) == (float(pdata["value"]), pdata["unit"]), (mname, pname)


def test_a_library_value_yaml_reads_as_a_string_is_a_number(tmp_path):
    lib = layer(tmp_path, DAMPER.format(value="1e-3", unit="kg*m^2"))  # YAML 1.1: the string '1e-3'
    assert load_library(layers=[lib]).modules["Damper"].parameters["D_i"].value == 1e-3
    bad = layer(tmp_path, DAMPER.format(value="'stiff'", unit="kg*m^2"), "bad.yaml")
    with pytest.raises(LibraryError, match="value must be a number, got 'stiff'"):
        load_library(layers=[bad])


# --- 2. a declaration must have its chain letter's type ------------------------------------

def test_a_declared_letter_of_another_type_is_a_letter_mismatch():
    err = failure("M-S-B-C-L\nB: Spring(K = 30 N*m/rad)", PortMismatchError)
    assert at(err) == (1, 5), err.render()
    assert "the chain letter B means Brake" in err.message and "declared as Spring at c.tb:2:1" in err.message
    assert "`B: Brake(...)`" in err.message
    assert compile_text("M-S-B-C-L\nB: Brake(B = 1e-3 kg*m^2)").modes  # the right type still compiles


# --- 3. an arm link's inertia about its centre of mass must be >= 0 --------------------------

ARM = "joint shoulder: M-S-B-C-L\njoint elbow: M-S-B-C-L on shoulder\n"


def test_a_link_with_a_negative_inertia_about_its_com_is_refused():
    text = ARM + ("shoulder.L: Link(L = 0.052 kg*m^2, L_m = 1.2 kg, L_cm = 0.2 m, length = 0.4 m)\n"
                  "elbow.L: Link(L = 0.001 kg*m^2, L_m = 0.6 kg, L_cm = 0.13 m, length = 0.3 m)\n"
                  "option payload = 0 kg")
    err = failure(text, InvalidValueError)
    assert at(err) == (4, 1), err.render()
    assert "elbow.L" in err.message and "0.001 - 0.01014 = -0.00914 kg*m^2" in err.message
    assert "raise elbow.L.L" in err.message


def test_the_link_check_uses_the_parameter_set_values():
    text = ARM + "elbow.L: Link(L_m = 2 kg)"
    assert compile_text(text).modes  # paper: L = 0.52 >= 2 * 0.2^2
    err = failure(text, InvalidValueError, params="calibrated")  # L = 0.052 < 0.08
    assert at(err) == (3, 1), err.render()
    assert "elbow.L.L = 0.052 kg*m^2 (parameter set calibrated)" in err.message and "-0.028" in err.message
    assert compile_text(ARM, params="calibrated").modes  # 1.2 kg at 0.2 m: 0.048 <= 0.052


# --- 4. one link per chain ---------------------------------------------------------------------

def test_two_links_are_refused_naming_both():
    text = "M-S-C\nL1: Link(a = rigid)\nL2: Link()\nconnect C.a -> L1.a\nconnect C.b -> L2.b"
    err = failure(text, AssemblyError)
    assert at(err) == (3, 1), err.render()
    assert "two links: L1 (at c.tb:2:1) and L2" in err.message


# --- 5. arm options once -------------------------------------------------------------------

def test_an_arm_option_given_twice_is_refused_at_the_second():
    err = failure(ARM + "option payload = 0.1 kg\noption payload = 5 kg", InvalidValueError)
    assert at(err) == (4, 8) and "option payload is given twice (first at c.tb:3:8)" in err.message


def test_every_repeated_arm_option_is_reported():
    err = failure(ARM + "option payload = 0.1 kg\noption payload = 5 kg\noption kinetic = spong\n"
                        "option kinetic = full", MultipleErrors)
    assert [at(e) for e in err.errors] == [(4, 8), (6, 8)]
    assert "option kinetic is given twice (first at c.tb:5:8)" in err.errors[1].message


# --- 6. smaller ones -----------------------------------------------------------------------

def test_a_byte_order_mark_is_not_a_character(tmp_path):
    path = tmp_path / "bom.tb"
    path.write_bytes("\ufeffM-S-B-C-L\n".encode("utf-8"))
    assert compile_file(path).state_names == ["theta", "psi", "q", "psi_dot", "q_dot"]
    assert compile_text("\ufeffM-S-B-C-L").modes
    path.write_bytes("\ufeffM-S-X-L\n".encode("utf-8"))
    with pytest.raises(TestbedError) as info:
        compile_file(path)
    assert at(info.value) == (1, 5)  # columns count from the first real character


def test_a_mode_name_testbed_uses_for_another_mode_is_refused_at_the_mode_line():
    err = failure("M-S-B-B-C-L\nmode B2 = B1", MechanicsError)
    assert at(err) == (2, 6), err.render()
    assert "mode name B2 is taken" in err.message and "engages B2" in err.message
    assert err.render().startswith("c.tb:2:6: error:")


def test_a_switch_listed_twice_in_a_mode_is_refused():
    err = failure("M-S-B-C-L\nmode X = B + B", AssemblyError)
    assert at(err) == (2, 14) and "switch B is listed twice (first at c.tb:2:10)" in err.message


def test_the_fixed_configs_still_compile():
    assert [m.name for m in compile_full("M-S-B-C-L").model.modes] == ["DEC", "SEA", "STG", "BRK"]
    assert math.isclose(body(compile_text("M-S-B-C-L"), "s").inertia, BASE_J_S + 1e-3, rel_tol=1e-12)


def test_a_rigid_links_negative_inertia_advice_names_the_link_not_the_spring():
    """On a rigid link (its body starts with the spring output's S_o) the advice had been "raise
    a.S.S_o", a spring shaft's part, for a link given too little inertia."""
    err = failure("joint a: M-S-L\na.L: Link(a = rigid, L = 0.001 kg*m^2, L_m = 1.2 kg, L_cm = 0.2 m)",
                  InvalidValueError)
    assert "raise a.L.L or lower a.L.L_m or a.L.L_cm" in err.message
