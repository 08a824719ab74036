"""Property-based tests: whatever the input, only testbed's own errors escape."""

import string

import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from testbed.cli import main
from testbed.compiler import compile_text
from testbed.errors import LibraryError, TestbedError
from testbed.compiler.library import default_library_path, parse_library
from testbed.compiler.parser import parse

FUZZ = settings(max_examples=150, deadline=10_000, suppress_health_check=[HealthCheck.too_slow])

TOKENS = ["M", "S", "B", "C", "L", "S2", "-", "-b-", "-a-", ":", "(", ")", ",", "=", "15", "0.3", "-1", "N*m/rad",
          "kg*m^2", "deg", "rigid", "free", "input", "b", "K", "L", "connect", "->", ".", "mode", "option", "+", "none",
          "\n", ";", " ", "#", "Spring", "Link", "Motor", "source", "torque", "eps", "nan", "1e999"]


@FUZZ
@given(st.text(alphabet=string.printable + "°µ→", max_size=80))
@example("M-S-\x00")
@example("\x0c")
@example("S: Spring(K = 1e999 N*m/rad)\nM-S-L")
def test_random_text_only_raises_testbed_errors(text):
    try:
        compile_text(text)
    except TestbedError:
        pass


@FUZZ
@given(st.lists(st.sampled_from(TOKENS), max_size=25))
@example(["M", "-", "S", "-", "L", "\n", "L", ":", "Link", "(", "a", "=", "rigid", ")"])
def test_random_tokens_only_raise_testbed_errors(tokens):
    try:
        compile_text(" ".join(tokens))
    except TestbedError:
        pass


MODULE_ARGS = {
    "M": ["source = velocity", "source = torque", "M = 1e-6 kg*m^2", "u_max = 2 rad/s"],
    "S": ["input = a", "input = b", "K = 5 N*m/rad", "K = 30 N*m/rad", "S_o = 0 kg*m^2", "phi_max = 20 deg", "K = -1 N*m/rad"],
    "B": ["B = 1e-3 kg*m^2", "delay_engage = 10 ms"],
    "C": ["C_i = 0 kg*m^2", "delay_release = 23 ms"],
    "L": ["a = rigid", "a = free", "L = 0.05 kg*m^2", "L_m = 2 kg", "L = 3 m"],
}


@st.composite
def chains(draw):
    middle = draw(st.lists(st.sampled_from("SBCL"), min_size=0, max_size=6))
    letters = ["M", *middle, "L"] if draw(st.booleans()) else [draw(st.sampled_from("MSBCL")), *middle]
    joins = [draw(st.sampled_from(["-", "-", "-", "-b-", "-a-"])) for _ in letters[1:]]
    chain = letters[0] + "".join(j + x for j, x in zip(joins, letters[1:]))
    lines = [chain]
    counts = {x: letters.count(x) for x in set(letters)}
    seen = {}
    for x in letters:
        seen[x] = seen.get(x, 0) + 1
        if draw(st.booleans()):
            name = x if counts[x] == 1 else f"{x}{seen[x]}"
            args = draw(st.lists(st.sampled_from(MODULE_ARGS[x]), max_size=2, unique=True))
            lines.append(f"{name}: {dict(M='Motor', S='Spring', B='Brake', C='Clutch', L='Link')[x]}({', '.join(args)})")
    return "\n".join(lines)


@settings(max_examples=120, deadline=10_000, suppress_health_check=[HealthCheck.too_slow])
@given(chains())
@example("M-S-B-C-L\nL: Link(a = rigid)")
@example("M-C-L")
@example("M-C-S-L\nS: Spring(input = b)\nM: Motor(source = torque)")
def test_random_chains_compile_or_diagnose(text):
    try:
        model = compile_text(text)
    except TestbedError as err:
        assert err.message
    else:
        assert model.nx == len(model.state_names) and model.modes


@pytest.mark.parametrize("text", ["M-S-Q", "M-S-L", "S: Spring(K = 3 kg)\nM-S-L", "\x00", "M-" * 40 + "L"])
def test_cli_never_prints_a_traceback(text, tmp_path, capsys):
    path = tmp_path / "c.tb"
    path.write_text(text)
    code = main(["compile", str(path)])
    err = capsys.readouterr().err
    assert code != 0 and "Traceback" not in err and err.strip()


BASE = yaml.safe_load(default_library_path().read_text())


def _mutate(data, path, value):
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


LEAVES = []


def _walk(node, path):
    if isinstance(node, dict):
        for k, v in node.items():
            _walk(v, path + [k])
    elif isinstance(node, list):
        for i, v in enumerate(node):
            _walk(v, path + [i])
    LEAVES.append(path)


_walk(BASE, [])
LEAVES = [p for p in LEAVES if p]


# after a mutated library loads, these configs compile against it or diagnose themselves;
# the second gives values with units, which checks the library's unit strings
LIBRARY_CONFIGS = ["M-S-B-C-L", "M-S-L\nL: Link(a = rigid, L = 0.5 kg*m^2)\nS: Spring(K = 5 N*m/rad, phi_max = 10 deg)"]


@settings(max_examples=150, deadline=10_000)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(LEAVES),
            st.one_of(st.none(), st.integers(-3, 3), st.floats(allow_nan=True), st.text(max_size=6),
                      st.lists(st.text(max_size=3), max_size=3), st.dictionaries(st.text(max_size=4), st.integers(), max_size=2)),
        ),
        min_size=1,
        max_size=3,
    )
)
@example([(["modules", "Spring", "parameters", "K", "unit"], "abc")])  # was pint's UndefinedUnitError
@example([(["modules", "Spring", "parameters", "K", "unit"], 5)])  # was a ValueError
@example([(["modules", "Link", "parameters", "L", "min"], "x")])
def test_random_library_yaml_is_refused_only_with_library_error(mutations):
    """A mutated library loads or raises `LibraryError` (nothing else); a library that loads
    compiles each config or the error is a `LibraryError` or a diagnostic at a place in the config."""
    import copy

    data = copy.deepcopy(BASE)
    for path, value in mutations:
        try:
            _mutate(data, path, value)
        except (KeyError, IndexError, TypeError):
            continue
    text = yaml.safe_dump(data)
    try:
        lib = parse_library(text, "fuzz.yaml")
    except LibraryError as err:
        assert "fuzz.yaml" in err.message, err.message  # the message names the library file
        return
    from testbed.compiler.assembly import assemble
    from testbed.compiler.lump import lump
    from testbed.compiler.mechanics import derive
    from testbed.compiler.emit import emit

    for config in LIBRARY_CONFIGS:
        try:
            emit(derive(lump(assemble(parse(config), lib))))
        except LibraryError:
            pass
        except TestbedError as err:
            assert err.pos is not None, f"{type(err).__name__} without a position: {err}"
