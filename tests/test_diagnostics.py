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


ORDERINGS = ["".join(p) for p in itertools.permutations("SBC")]


@pytest.mark.parametrize("order", ORDERINGS)
@pytest.mark.parametrize(
    "extra",
    ["", "L: Link(a = rigid)", "M: Motor(source = torque)\nS: Spring(input = b)\nL: Link(a = rigid)"],
    ids=["default", "rigid-link", "torque-clutched"],
)
def test_every_ordering_compiles_or_explains(order, extra, tmp_path):
    """Each of the six orderings of S, B, C between M and L gives a model or a diagnostic."""
    path = tmp_path / "c.tb"
    path.write_text("M-" + "-".join(order) + "-L\n" + extra + "\n")
    try:
        model = compile_file(path)
    except errors.TestbedError as err:
        assert err.pos is not None and err.pos.line >= 1
        assert len(err.message) > 20
    else:
        assert model.link_velocity_index > 0 and len(model.modes) >= 1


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
