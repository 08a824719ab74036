"""Every diagnostic: error class, file:line:col, message, exit code, no traceback.

Each file in tests/configs/bad/ starts with ``# expect: <ErrorClass> <line>:<col> <fragment>``.
"""

import itertools
import re

import pytest

import testbed.errors as errors
from testbed.cli import main
from testbed.compiler import compile_file

from conftest import TEST_CONFIGS

BAD = sorted((TEST_CONFIGS / "bad").glob("*.tb"))


def expectation(path):
    m = re.match(r"# expect: (\w+) (\d+):(\d+) (.*)", path.read_text().splitlines()[0])
    assert m, f"{path.name} lacks an '# expect:' header"
    return getattr(errors, m.group(1)), int(m.group(2)), int(m.group(3)), m.group(4).strip()


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_config_api(path):
    cls, line, col, fragment = expectation(path)
    with pytest.raises(errors.TestbedError) as info:
        compile_file(path)
    err = info.value
    # several diagnostics come as one MultipleErrors, sorted by position: the header names the first
    first = err.errors[0] if isinstance(err, errors.MultipleErrors) else err
    assert type(first) is cls, err.render()
    assert (first.pos, first.message) == (err.pos, err.message)
    assert (err.pos.line, err.pos.column) == (line, col), err.render()
    assert fragment in err.message


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_config_cli(path, capsys):
    cls, line, col, fragment = expectation(path)
    code = main(["compile", str(path)])
    out = capsys.readouterr()
    assert code == 2
    assert "Traceback" not in out.err
    first = out.err.splitlines()[0]
    assert first.startswith(f"{path}:{line}:{col}: error: ")
    assert fragment in out.err
    # the source line and a caret under the column
    lines = out.err.splitlines()
    assert lines[1].strip() == path.read_text().splitlines()[line - 1].strip()
    assert lines[2].index("^") == col + 1


EXTRAS = {
    "default": "",
    "rigid-link": "L: Link(a = rigid)",
    "input-b": "S: Spring(input = b)",
    "input-b-rigid-link": "S: Spring(input = b)\nL: Link(a = rigid)",
    "torque-clutched": "M: Motor(source = torque)\nS: Spring(input = b)\nL: Link(a = rigid)",
}
_ON_NOTHING_FREE = (errors.AssemblyError, "acts on nothing: C.b^m is not connected")
_ON_NOTHING_BEARING = (errors.AssemblyError, "acts on nothing: C.b^m is connected only to S.b^f, a free-running "
                       "bearing, so engaging it would move no mass; to drive S from it use `S: Spring(input = b)`")
_SELF_CLUTCH = (errors.AssemblyError, "clutch C joins body J_l to itself")
_MOTOR_CLUTCH = (errors.MechanicsError, "velocity-source motor cannot express this")
_UNDRIVEN = (errors.AssemblyError, "link L can never be driven by the motor")

# The README's table "The six orderings of S, B and C", row by row, with the fixes its
# last two rows name applied one at a time.  A model: its modes as (name, engaged switches,
# motor held); a diagnostic: its class, column (all on line 1) and a message fragment.
ORDERINGS = [
    ("S-B-C", "default", [("DEC", "", False), ("SEA", "C", False), ("STG", "B", False), ("BRK", "B+C", False)]),
    ("S-B-C", "rigid-link", (*_SELF_CLUTCH, 7)),
    ("S-B-C", "torque-clutched", (*_SELF_CLUTCH, 7)),
    ("B-S-C", "default", [("DEC", "", False), ("SEA", "C", False), ("B", "B", True), ("B_C", "B+C", True)]),
    ("B-S-C", "rigid-link", (*_SELF_CLUTCH, 7)),
    ("B-S-C", "torque-clutched", (*_SELF_CLUTCH, 7)),
    ("S-C-B", "default", (*_ON_NOTHING_FREE, 5)),
    ("S-C-B", "rigid-link", (*_ON_NOTHING_FREE, 5)),
    ("S-C-B", "torque-clutched", (*_ON_NOTHING_FREE, 5)),
    ("C-B-S", "default", (*_ON_NOTHING_FREE, 3)),
    ("C-B-S", "rigid-link", (*_ON_NOTHING_FREE, 3)),
    ("C-B-S", "torque-clutched", (*_ON_NOTHING_FREE, 3)),
    ("B-C-S", "default", (*_ON_NOTHING_BEARING, 5)),
    ("B-C-S", "rigid-link", (*_ON_NOTHING_BEARING, 5)),
    ("B-C-S", "input-b", (*_UNDRIVEN, 9)),
    ("B-C-S", "input-b-rigid-link", (*_MOTOR_CLUTCH, 5)),
    ("B-C-S", "torque-clutched", [("FREE", "", False), ("SEA", "C", False), ("B", "B", False), ("STG", "B+C", False)]),
    ("C-S-B", "default", (*_ON_NOTHING_BEARING, 3)),
    ("C-S-B", "rigid-link", (*_ON_NOTHING_BEARING, 3)),
    ("C-S-B", "input-b", (*_UNDRIVEN, 9)),
    ("C-S-B", "input-b-rigid-link", (*_MOTOR_CLUTCH, 3)),
    ("C-S-B", "torque-clutched", [("DEC", "", False), ("B", "B", False), ("SEA", "C", False), ("C_B", "C+B", False)]),
]


@pytest.mark.parametrize("order, extra, expected", ORDERINGS, ids=[f"M-{o}-L-{e}" for o, e, _ in ORDERINGS])
def test_the_six_orderings_give_the_readme_outcome(order, extra, expected, tmp_path):
    path = tmp_path / "c.tb"
    path.write_text(f"M-{order}-L\n{EXTRAS[extra]}\n")
    if isinstance(expected, list):
        model = compile_file(path)
        got = [(m.name, "+".join(m.engaged), m.motor_locked) for m in model.modes]
        assert got == expected
        return
    cls, fragment, column = expected
    with pytest.raises(errors.TestbedError) as info:
        compile_file(path)
    err = info.value
    assert type(err) is cls, err.render()  # exactly one diagnostic, not several
    assert (err.pos.path, err.pos.line, err.pos.column) == (str(path), 1, column), err.render()
    assert fragment in err.message


def test_the_orderings_table_covers_every_permutation():
    assert {o for o, _, _ in ORDERINGS} == {"-".join(p) for p in itertools.permutations("SBC")}


@pytest.mark.parametrize(
    "chain, compiles",
    [
        ("M-S-S-L\nL: Link(a = rigid)", True),  # two springs in series
        ("M-S-B-B-C-L", True),  # two brakes on one body: a redundant row
        ("M-S-B-C-S-L", False),  # the clutch output faces S2's b^f bearing
        ("M-S-C-C-L", False),  # C1's b output faces C2, which has no b input
        ("M-S-B-C-S-B-C-L\nS2: Spring(input = b)", True),  # 4 switches, 16 modes
        ("M-B-B-L\nL: Link(a = rigid)", False),  # link rigid on the velocity-source motor
    ],
)
def test_repeated_modules_compile_or_explain(chain, compiles):
    from testbed import compile_text

    if compiles:
        assert compile_text(chain).modes
    else:
        with pytest.raises(errors.TestbedError) as info:
            compile_text(chain)
        assert info.value.pos is not None and info.value.pos.line >= 1 and len(info.value.message) > 30


def test_several_errors_are_reported_sorted(tmp_path, capsys):
    path = tmp_path / "two.tb"
    path.write_text("M-S-X-L\nY: Sprng()\n")
    code = main(["compile", str(path)])
    err = capsys.readouterr().err
    assert code == 2
    assert "two.tb:1:5: error" in err and "two.tb:2:4: error" in err
    assert err.index("two.tb:1:5") < err.index("two.tb:2:4")


def test_every_clutch_the_velocity_motor_cannot_express_is_reported():
    from testbed import compile_text

    text = ("M-C1-C2\nC1: Clutch()\nC2: Clutch()\nS1: Spring(input = b)\nS2: Spring(input = b)\n"
            "L: Link(a = rigid)\nconnect C1.b -> S1.b\nconnect C2.b -> S2.b\nconnect S2.a -> L.a\n")
    with pytest.raises(errors.MultipleErrors) as info:
        compile_text(text, "two.tb")
    errs = info.value.errors
    assert [(type(e), e.pos.line, e.pos.column) for e in errs] == [(errors.MechanicsError, 2, 1), (errors.MechanicsError, 3, 1)]
    assert "clutch C1 couples body J_r1" in errs[0].message and "clutch C2 couples body J_r2" in errs[1].message
    assert all("Motor(source = torque)" in e.message for e in errs)
    assert compile_text(text.replace("M-C1-C2\n", "M-C1-C2\nM: Motor(source = torque)\n")).modes
