"""Leftovers the compiler and the log reader took wrongly or explained badly: a negative unit
exponent, a declaration of a repeated chain letter, a library bound that is not a number, a
parameter set without values, an arm link's length of 0, a log cell `1_000`."""

from __future__ import annotations

import math

import pytest
import yaml

from conftest import CONFIGS
from testbed.compiler import compile_text
from testbed.compiler.library import default_library_path, load_library, load_parameter_set, parse_library
from testbed.errors import AssemblyError, DataError, LibraryError, UnknownParameterError
from testbed.identify.data import read_run

BSA = "M-S-B-C-L"


def _value(model, name):
    return float(model.p0()[model.param_index(name)])


# --- 1. a negative unit exponent, as pint reads it ------------------------------------------


@pytest.mark.parametrize("unit, factor", [
    ("N*m*s*rad^-1", 1.0),
    ("N*m*s*rad**-1", 1.0),
    ("N*m*s^+1*rad^-1", 1.0),
    ("N*m*s*deg^-1", 180 / math.pi),
])
def test_a_negative_unit_exponent_is_read_and_converted(unit, factor):
    """`rad^-1` had been "2:30: unexpected '-1'; expected ')', ',', a name, end of line"."""
    model = compile_text(f"{BSA}\nS: Spring(d = 0.05 {unit})")
    assert _value(model, "S.d") == pytest.approx(0.05 * factor, rel=1e-12)  # in N*m*s/rad


def test_a_negative_exponent_of_the_wrong_dimension_is_a_unit_error_at_the_value():
    from testbed.errors import UnitError

    with pytest.raises(UnitError) as info:
        compile_text(f"{BSA}\nS: Spring(d = 0.05 N*m*rad^-1)", path="x.tb")
    assert (info.value.pos.line, info.value.pos.column) == (2, 15)
    assert "has dimension" in info.value.message


# --- 2. `S:` for a letter the chain repeats -------------------------------------------------


def test_declaring_a_repeated_chain_letter_is_refused_at_the_declaration():
    """`M-S-B-C-S-L` has S1 and S2; `S:` had made both one instance: "port S.a^f is joined twice"."""
    with pytest.raises(AssemblyError) as info:
        compile_text("M-S-B-C-S-L\nS: Spring(input = b)\nL: Link(a = rigid)", path="x.tb")
    assert "the chain has two S: declare them as S1 and S2" in info.value.message
    assert "joined twice" not in str(info.value)
    assert (info.value.pos.line, info.value.pos.column) == (2, 1)


def test_declaring_one_of_the_numbered_letters_still_works():
    model = compile_text("M-S-B-C-S-L\nS2: Spring(input = b, K = 30 N*m/rad)\nL: Link(a = rigid)")
    assert _value(model, "S2.K") == 30.0


# --- 3. a library bound that is not a number ------------------------------------------------


def _library_with(key, bound):
    data = yaml.safe_load(default_library_path().read_text())
    data["modules"]["Spring"]["parameters"]["K"][key] = bound
    return yaml.safe_dump(data)


@pytest.mark.parametrize("key, bound", [("min", "zero"), ("min_exclusive", "zero"), ("min", True),
                                        ("min", float("nan")), ("min_exclusive", [0])])
def test_a_library_bound_that_is_not_a_number_names_the_file_and_key(key, bound):
    """`min: zero` had been "malformed library: TypeError: '<' not supported between ..."."""
    with pytest.raises(LibraryError) as info:
        parse_library(_library_with(key, bound), "lib.yaml")
    message = info.value.message
    assert message.startswith("lib.yaml") and "Spring.parameters.K" in message
    assert f"{key} must be a finite number" in message and "TypeError" not in message


def test_a_library_bound_yaml_reads_as_a_string_is_a_number():
    lib = parse_library(_library_with("min", "1e-3"), "lib.yaml")
    assert lib.modules["Spring"].parameters["K"].min == 0.001


# --- 4. a parameter set without values ------------------------------------------------------


@pytest.mark.parametrize("text", ["name: x\n", "name: x\ndoc: nothing\n", "name: x\nmodules:\n"])
def test_a_parameter_set_without_values_is_refused_as_an_empty_one(text, tmp_path):
    path = tmp_path / "set.yaml"
    path.write_text(text)
    with pytest.raises(LibraryError) as info:
        load_parameter_set(str(path), load_library())
    assert "set.yaml" in info.value.message and "the parameter set has no values" in info.value.message


@pytest.mark.parametrize("text", ["name: x\nmodules: {}\n", "name: x\nmodel: {eps: 0.02 rad/s}\n"])
def test_a_parameter_set_that_says_its_values_is_read(text, tmp_path):
    path = tmp_path / "set.yaml"
    path.write_text(text)
    assert load_parameter_set(str(path), load_library()).name == "x"
    assert load_parameter_set("paper", load_library()).values == {}  # `modules: {}`: the library's own


# --- 5. an arm link of length 0 -------------------------------------------------------------


@pytest.mark.parametrize("length", ["0 m", "-1 m", "0 mm"])
def test_a_link_length_out_of_range_is_refused_at_the_value_with_one_bound(length):
    """0 m had said "must be > 0" at the `joint` line, -1 m "must be >= 0 m" at the value."""
    text = (CONFIGS / "arm2_bsa.tb").read_text().replace("length = 0.3 m", f"length = {length}")
    with pytest.raises(UnknownParameterError) as info:
        compile_text(text, path="arm.tb")
    assert "elbow.L.length must be > 0 m" in info.value.message
    line = next(k for k, row in enumerate(text.split("\n"), 1) if row.startswith("elbow.L:"))
    assert (info.value.pos.line, info.value.pos.column) == (line, text.split("\n")[line - 1].index(length) + 1)


# --- 6. a log cell with an underscore ---------------------------------------------------------


def test_a_log_cell_with_an_underscore_is_not_a_number(tmp_path):
    """Python's float() reads `1_000` as 1000: it had been taken silently."""
    model = compile_text(BSA, params="calibrated")
    rows = [f"{k / 1000},0,1,0,{'1_000' if k == 3 else 0}" for k in range(6)]
    f = tmp_path / "run.csv"
    f.write_text("t,u,cmd_B,cmd_C,q\n" + "\n".join(rows) + "\n")
    with pytest.raises(DataError) as info:
        read_run(str(f), model)
    assert info.value.message == f"{f}:5: column 'q' holds '1_000', not a number"
    f.write_text("t,u,cmd_B,cmd_C,q\n" + "\n".join(r.replace("1_000", " 1e3 ") for r in rows) + "\n")
    assert read_run(str(f), model).measured["q"][3] == 1000.0  # a plain number still reads
