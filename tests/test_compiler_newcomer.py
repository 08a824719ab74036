"""What a newcomer's first configs showed the compiler took silently or explained badly: a chain
line joined to nothing, a repeated letter read as the same module, a unit on a plain number,
a nan value with a unit, a mode named `none`."""

from __future__ import annotations

import pytest

from testbed.cli import main
from testbed.compiler import compile_text
from testbed.compiler.parser import parse
from testbed.errors import AssemblyError, ConfigSyntaxError, InvalidValueError, UnitError


def _refused(text, cls):
    with pytest.raises(cls) as info:
        compile_text(text, path="x.tb")
    err = info.value
    assert type(err) is cls, err.render()
    return err


def _at(err, line, column):
    assert (err.pos.path, err.pos.line, err.pos.column) == ("x.tb", line, column), err.render()
    assert err.render().splitlines()[-1].index("^") == column + 1  # two spaces of indent


def _cli(tmp_path, capsys, text):
    path = tmp_path / "x.tb"
    path.write_text(text)
    code = main(["compile", str(path)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err, str(path)


# --- 1. a chain line that shares no module with the motor's chain ---------------------------


def test_a_chain_line_not_connected_to_the_motor_is_refused_at_its_line():
    """`B-S` had compiled: two bodies nothing moves, and modes FREE and B."""
    err = _refused("M-S-L\nL: Link(a = rigid)\nB-S", AssemblyError)
    _at(err, 3, 1)
    assert "chain `B-S` is not connected to the motor's chain `M-S-L` (line 1)" in err.message
    assert "(B, S2)" in err.message and "nothing can move them" in err.message
    # the S of line 3 is a second spring; it cannot be S1, whose a^f the motor already drives
    assert "The S at 3:3 is a new Spring, S2, not S1 of line 1" in err.message
    assert "S1.a^f is already joined" in err.message
    assert "a module both lines name" in err.message and "connect" in err.message


def test_a_chain_line_with_only_new_modules_says_how_to_join_it():
    err = _refused("M-S-L\nL: Link(a = rigid)\nB-C", AssemblyError)
    _at(err, 3, 1)
    assert "chain `B-C` is not connected to the motor's chain `M-S-L`" in err.message
    assert "declare it once" in err.message and "write that name in both lines" in err.message


def test_the_cli_refuses_a_disconnected_chain_with_exit_2(tmp_path, capsys):
    code, err, path = _cli(tmp_path, capsys, "M-S-L\nL: Link(a = rigid)\nB-S\n")
    assert code == 2
    assert err.startswith(f"{path}:3:1: error: chain `B-S` is not connected")


def test_a_chain_line_naming_a_declared_module_joins_the_first():
    """The language's rule: a declared name is one module in every line."""
    for text in ("M-S-B\nB-C-L\nB: Brake()", "M-S-brake\nbrake-C-L\nbrake: Brake()"):
        model = compile_text(text)
        assert model.state_names == ["theta", "psi", "q", "psi_dot", "q_dot"]
        assert len(model.modes) == 4


def test_a_connect_line_joins_two_chain_lines():
    model = compile_text("M-S-B\nC-L\nconnect B.a -> C.a")
    assert [m.name for m in model.modes] == ["DEC", "SEA", "STG", "BRK"]


def test_modules_joined_only_to_each_other_by_connect_are_refused_at_the_connect():
    err = _refused("M-S-L\nL: Link(a = rigid)\nXb: Brake()\nYc: Clutch()\nconnect Xb.a -> Yc.a", AssemblyError)
    _at(err, 5, 1)
    assert "Xb and Yc, joined by `connect` lines, are not connected to the motor's chain `M-S-L`" in err.message


# --- 2. a letter repeated in a second line is a new module ----------------------------------


def test_a_split_chain_names_the_new_brake_and_the_declaration_that_joins_it():
    """`M-S-B` + `B-C-L` had blamed L.a^f and suggested `L: Link(a = rigid)`, which then gave
    "clutch C joins body J_l to itself"; the cause, B2-C-L joined to nothing, was never named."""
    err = _refused("M-S-B\nB-C-L", AssemblyError)
    _at(err, 2, 1)
    assert "chain `B-C-L` is not connected to the motor's chain `M-S-B` (line 1)" in err.message
    assert "(B2, C, L)" in err.message
    assert "The B at 2:1 is a new Brake, B2, not B1 of line 1" in err.message
    assert "declare it: `B: Brake()`" in err.message
    assert "Link(a = rigid)" not in err.message and "can never be driven" not in err.message
    # the fix it names compiles to the BSA
    assert [m.name for m in compile_text("M-S-B\nB-C-L\nB: Brake()").modes] == ["DEC", "SEA", "STG", "BRK"]


def test_a_split_chain_with_a_declared_numbered_name_says_to_write_it():
    err = _refused("M-S-B\nB-C-L\nB1: Brake()", AssemblyError)
    _at(err, 2, 1)
    assert "write `B1` in line 2" in err.message
    assert compile_text("M-S-B1\nB1-C-L\nB1: Brake()").modes


# --- 3. a unit on a dimensionless parameter -------------------------------------------------


@pytest.mark.parametrize("written, fragment", [
    ("108 rad", "M.gear = 108 rad has an angle, but M.gear is a plain number (dimensionless): did you mean `108`?"),
    ("108 deg", "did you mean `108`?"),
    ("108 kg", "M.gear needs a plain number (dimensionless), e.g. `108`"),
])
def test_a_unit_on_the_gear_ratio_suggests_the_bare_number(written, fragment):
    err = _refused(f"M-S-L\nL: Link(a = rigid)\nM: Motor(gear = {written})", UnitError)
    _at(err, 3, 17)
    assert fragment in err.message
    assert "dimensionless`" not in err.message


def test_a_word_for_the_gear_ratio_asks_for_a_number_not_a_unit():
    err = _refused("M-S-L\nL: Link(a = rigid)\nM: Motor(gear = fast)", UnitError)
    _at(err, 3, 17)
    assert "M.gear needs a number, e.g. `gear = 108`" in err.message


def test_the_bare_gear_ratio_still_compiles():
    model = compile_text("M-S-L\nL: Link(a = rigid)\nM: Motor(gear = 100)")
    assert float(model.p0()[model.param_index("M.gear")]) == 100.0


# --- 4. nan (or inf) with a unit ------------------------------------------------------------


@pytest.mark.parametrize("text, line, column, fragment", [
    ("M-S-L\nL: Link(L = nan kg*m^2)", 2, 13, "L = nan is not a value ('nan' is not a number"),
    ("M-S-L\nL: Link(L = nan kg)", 2, 13, "L = nan is not a value"),
    ("M-S-L\nL: Link(L_m = 1 kg, L = -inf kg*m^2)", 2, 25, "L = -inf is not a value"),
    ("M-S-L\noption eps = NaN rad/s", 2, 14, "eps = NaN is not a value"),
])
def test_nan_with_a_unit_is_not_a_value_at_the_nan(text, line, column, fragment):
    """`L = nan kg*m^2` had been "unexpected character '*'; expected '='" at the `*`."""
    with pytest.raises(ConfigSyntaxError) as info:
        parse(text, "x.tb")
    err = info.value
    _at(err, line, column)
    assert fragment in err.message
    assert "unexpected" not in err.message and "expected '='" not in err.message


def test_nan_without_a_unit_is_not_a_value_either():
    err = _refused("M-S-L\nL: Link(L = nan)", InvalidValueError)
    _at(err, 2, 13)
    assert "L.L = nan is not a value ('nan' is not a number" in err.message
    assert "needs a number with a unit" not in err.message


def test_a_syntax_error_after_a_nan_argument_is_still_its_own():
    with pytest.raises(ConfigSyntaxError) as info:
        parse("M-S-L\nS: Spring(K = nan, d = 0.1 N*m*s/rad e = 1)", "x.tb")
    assert "is a ',' missing before 'e'?" in info.value.message


def test_the_cli_shows_nan_at_its_column(tmp_path, capsys):
    code, err, path = _cli(tmp_path, capsys, "M-S-L\nL: Link(L = nan kg*m^2)\n")
    assert code == 2
    assert err.startswith(f"{path}:2:13: error: L = nan is not a value")


# --- 5. `none` as a mode name ---------------------------------------------------------------


@pytest.mark.parametrize("text, column", [("mode none = B", 6), ("mode None = B + C", 6), ("mode  NONE = none", 7)])
def test_none_cannot_name_a_mode(text, column):
    """`mode none = B` had named the braked mode "none", the word for no engaged switch."""
    err = _refused(f"M-S-B-C-L\n{text}", AssemblyError)
    _at(err, 2, column)
    assert "cannot name a mode" in err.message and "`none` is the word for no engaged switch" in err.message
    assert "choose another name" in err.message


def test_none_still_means_no_switch_on_the_right():
    model = compile_text("M-S-B-C-L\nmode IDLE = none")
    assert [m.name for m in model.modes][0] == "IDLE"


def test_none_cannot_name_an_instance():
    """A brake declared `none: Brake()` would make `mode X = none` mean either no switch or it."""
    from testbed.compiler import compile_text
    from testbed.errors import TestbedError

    with pytest.raises(TestbedError) as info:
        compile_text("M-S-none-C-L\nnone: Brake()", "x.tb")
    assert info.value.render().startswith("x.tb:2:1: error: instance name 'none' is reserved")
    assert "unknown module or instance" not in info.value.render()  # the chain's `none` is that declaration
