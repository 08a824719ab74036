"""The module library (YAML) and parameter sets: what loads, what each module resolves to, and
that every defect is a `LibraryError` naming the file."""

import copy
import math

import pytest
import yaml

from testbed.compiler.library import (available_parameter_sets, default_library_path, load_library,
                                      load_parameter_set, parse_library)
from testbed.errors import LibraryError
from testbed.model import MotorSource, SwitchKind

# Tab. II of the paper, typed in from the table (not from the library file)
TAB2 = {("Motor", "M"): 3.7e-7, ("Spring", "S_i"): 5.3e-4, ("Spring", "S_o"): 5.8e-3, ("Spring", "T_i"): 6.4e-4,
        ("Spring", "T_o"): 1.4e-4, ("Brake", "B"): 7.0e-4, ("Clutch", "C_i"): 1.0e-3, ("Link", "L"): 5.2e-1}
BASE = yaml.safe_load(default_library_path().read_text())


def test_default_library_has_the_five_modules_with_tab2_inertias():
    lib = load_library()
    assert {m: lib.modules[m].letter for m in lib.modules} == {"Motor": "M", "Spring": "S", "Brake": "B",
                                                                "Clutch": "C", "Link": "L"}
    assert lib.letters == ["M", "S", "B", "C", "L"] and lib.by_letter("C").name == "Clutch" and lib.by_letter("X") is None
    for (module, param), value in TAB2.items():
        spec = lib.modules[module].parameters[param]
        assert spec.value == pytest.approx(value, rel=1e-12) and spec.unit == "kg*m^2"
    assert set(lib.model_parameters) >= {"g", "eps"}


def test_variants_resolve_to_typed_definitions():
    lib = load_library()
    motor = lib.modules["Motor"]
    assert motor.resolve({}).actuator.source is MotorSource.VELOCITY
    assert motor.resolve({"source": "torque"}).actuator.source is MotorSource.TORQUE
    assert lib.modules["Brake"].resolve({}).switches[0].kind is SwitchKind.BRAKE
    clutch = lib.modules["Clutch"].resolve({}).switches[0]
    assert clutch.kind is SwitchKind.CLUTCH and clutch.kind == "clutch" and len(clutch.shafts) == 2
    spring = lib.modules["Spring"]
    shafts = {s.name: s.ports for s in spring.resolve({}).shafts}
    assert "a^f" in shafts["input"] and "b^f" not in shafts["input"]  # b^f is a bearing by default
    shafts_b = {s.name: s.ports for s in spring.resolve({"input": "b"}).shafts}
    assert "b^f" in shafts_b["input"]
    link_free = {p for s in lib.modules["Link"].resolve({}).shafts for p in s.ports}
    link_rigid = {p for s in lib.modules["Link"].resolve({"a": "rigid"}).shafts for p in s.ports}
    assert "a^f" not in link_free and "a^f" in link_rigid


def test_load_library_is_cached_and_reads_a_path(tmp_path):
    assert load_library() is load_library()
    path = tmp_path / "lib.yaml"
    path.write_text(default_library_path().read_text())
    assert set(load_library(path).modules) == set(load_library().modules)
    with pytest.raises(LibraryError, match="cannot read library"):
        load_library(tmp_path / "missing.yaml")


def mutated(path, value):
    data = copy.deepcopy(BASE)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return yaml.safe_dump(data)


@pytest.mark.parametrize(
    "path, value, fragment",
    [
        (["modules", "Spring", "letter"], "M", "letter M is already used by Motor"),
        (["modules", "Brake", "letter"], "b", "letter must be one capital letter"),
        (["modules", "Spring", "parameters", "K", "value"], float("nan"), "must be finite"),
        (["modules", "Spring", "parameters", "K", "value"], "stiff", "value must be a number"),
        (["modules", "Spring", "parameters", "K", "vlaue"], 1.0, "unknown key 'vlaue'"),
        (["modules", "Spring", "parameters", "K", "min"], "x", "malformed library"),
        (["modules", "Spring", "ports"], ["a^f"], "not among the ports"),
        (["modules", "Spring", "ports"], ["a^x"], "must look like a^f"),
        (["modules", "Motor", "variants", "source", "options", "torque", "actuator", "source"], "current",
         "actuator.source must be 'velocity' or 'torque', got 'current' (variants {'source': 'torque'})"),
        (["modules", "Brake", "switches", 0, "kind"], "latch", "kind must be 'brake' or 'clutch'"),
        (["modules", "Link", "role"], "arm", "role must be 'link'"),
        (["modules", "Link", "shafts"], {}, "a link module needs a shaft with parts"),
        (["modules", "Spring", "variants", "input", "default"], "c", "is not an option"),
        (["model", "parameters", "eps"], KeyError, "must define 'eps'"),
        (["modules"], {}, "non-empty 'modules'"),
    ],
)
def test_library_defects_are_library_errors_naming_the_file(path, value, fragment):
    with pytest.raises(LibraryError) as info:
        parse_library(mutated(path, value), "lib.yaml")
    assert fragment in info.value.message and info.value.message.startswith("lib.yaml")


def test_invalid_yaml_names_line_and_column():
    with pytest.raises(LibraryError, match=r"^lib.yaml:3:1: invalid YAML"):
        parse_library("modules:\n  Motor: [\n", "lib.yaml")


def test_a_unit_pint_cannot_read_is_the_library_s_defect():
    from testbed.compiler import compile_text

    text = mutated(["modules", "Spring", "parameters", "K", "unit"], "newton_per_blob")
    lib = parse_library(text, "lib.yaml")  # unit strings are checked when a value is converted
    import tempfile
    from pathlib import Path

    tmp = Path(tempfile.mkdtemp()) / "lib.yaml"
    tmp.write_text(text)
    with pytest.raises(LibraryError, match="unit 'newton_per_blob'"):
        compile_text("M-S-L\nS: Spring(K = 5 N*m/rad)\nL: Link(a = rigid)", library=str(tmp))
    assert lib.modules["Spring"].parameters["K"].unit == "newton_per_blob"


def test_parameter_sets_change_only_what_they_name():
    lib = load_library()
    assert {"paper", "calibrated"} <= set(available_parameter_sets())
    cal = load_parameter_set("calibrated", lib)
    assert cal.name == "calibrated" and cal.values
    assert {module for module, _ in cal.values} == {"Link"}
    assert load_parameter_set(None, lib).name == "paper"


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("modules: {Sprng: {K: 5 N*m/rad}}", "unknown module type 'Sprng' (did you mean 'Spring'?)"),
        ("modules: {Spring: {Kk: 5 N*m/rad}}", "Spring has no parameter 'Kk'"),
        ("modules: {Spring: {K: 5 kg}}", "has dimension"),
        ("modules: {Spring: {K: fast}}", "cannot read a number"),
        ("modules: {Spring: {K: -5 N*m/rad}}", "K"),
        ("modules: [Spring]", "modules must be a mapping"),
        ("modules: {Spring: [K]}", "Spring must be a mapping"),
        ("colour: red", "unknown key 'colour'"),
        ("modules: {Spring: {K: [", f"set.yaml:1:{len('modules: {Spring: {K: [') + 1}: invalid YAML"),  # at its end
        # plain YAML kept the last of a repeated key, and an empty file was the library's values
        ("modules:\n  Spring:\n    K: 5 N*m/rad\n    K: 6 N*m/rad\n", "set.yaml:4:5: key 'K' is given twice (first on line 3)"),
        ("# nothing yet\n", "the parameter set is empty"),
        ("S.K: 5 N*m/rad", "unknown key 'S.K'; a parameter set has the keys name, doc, model and modules"),
    ],
)
def test_parameter_set_defects_are_library_errors_naming_the_file(text, fragment, tmp_path):
    path = tmp_path / "set.yaml"
    path.write_text(text)
    with pytest.raises(LibraryError) as info:
        load_parameter_set(str(path), load_library())
    assert fragment in info.value.message and "set.yaml" in info.value.message


def test_unknown_parameter_set_names_suggest_and_list():
    with pytest.raises(LibraryError, match=r"unknown parameter set 'calibratd' \(did you mean 'calibrated'\?\)"):
        load_parameter_set("calibratd", load_library())
    with pytest.raises(LibraryError, match="no such file"):
        load_parameter_set("missing/set.yaml", load_library())


def test_a_parameter_set_value_is_si():
    lib = load_library()
    ps = load_parameter_set(str(_write_set("modules: {Spring: {K: 0.2618 N*m/deg, phi_max: 10 deg}}")), lib)
    assert ps.values[("Spring", "K")] == pytest.approx(0.2618 * 180 / math.pi, rel=1e-12)
    assert ps.values[("Spring", "phi_max")] == pytest.approx(math.radians(10), rel=1e-12)


def _write_set(text):
    import tempfile
    from pathlib import Path

    path = Path(tempfile.mkdtemp()) / "s.yaml"
    path.write_text(text)
    return path
