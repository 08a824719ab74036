"""Stage 2: assembly — instances, chain letters, joins, the rigid graph, and its diagnostics."""

import math

import networkx as nx
import pytest

from testbed.compiler.assembly import assemble
from testbed.compiler.library import load_library, load_parameter_set
from testbed.compiler.parser import parse
from testbed.errors import (AssemblyError, InvalidValueError, MultipleErrors, PortMismatchError, TestbedError, UnitError,
                            UnknownModuleError, UnknownParameterError, UnknownPortError)

LIB = load_library()


def assembled(text, params=None):
    return assemble(parse(text, "a.tb"), LIB, load_parameter_set(params, LIB) if params else None)


def test_chain_letters_become_instances_in_chain_order():
    a = assembled("M-S-B-C-L")
    assert [(i.name, i.type.name, i.order) for i in a.instances] == [
        ("M", "Motor", 0), ("S", "Spring", 1), ("B", "Brake", 2), ("C", "Clutch", 3), ("L", "Link", 4)]
    assert [(i.pos.line, i.pos.column) for i in a.instances] == [(1, 1), (1, 3), (1, 5), (1, 7), (1, 9)]
    assert a.parameter_set == "paper" and a.path == "a.tb"


def test_a_repeated_letter_is_numbered_and_a_declaration_names_one_of_them():
    a = assembled("M-S-S-L\nS2: Spring(K = 30 N*m/rad)\nL: Link(a = rigid)")
    assert [i.name for i in a.instances] == ["M", "S1", "S2", "L"]
    assert a.instance("S2").values["K"] == 30.0
    assert a.instance("S1").values["K"] == LIB.modules["Spring"].parameters["K"].value
    assert a.instance("S2").pos.line == 2  # a declared instance is placed at its declaration
    with pytest.raises(KeyError):
        a.instance("S")


def test_the_chain_rule_joins_every_output_to_the_input_of_its_letter():
    a = assembled("M-S-B-C-L")
    joins = {(c.source, c.target) for c in a.connections}
    # M has only a^m; S has a^m (and the b^f bearing); B and C pass a through; C's b^m drives L's b^f
    assert (("M", "a^m"), ("S", "a^f")) in joins
    assert (("C", "b^m"), ("L", "b^f")) in joins
    for (src, dst) in joins:
        assert src[1].endswith("^m") and dst[1].endswith("^f") and src[1][0] == dst[1][0]
        assert a.instance(src[0]).order + 1 == a.instance(dst[0]).order  # neighbours in the chain


def test_a_lettered_join_joins_only_that_letter():
    def from_c(text):
        return [(c.source, c.target) for c in assembled(text).connections if c.source[0] == "C"]

    assert from_c("M-S-C-L") == [(("C", "a^m"), ("L", "a^f")), (("C", "b^m"), ("L", "b^f"))]
    assert from_c("M-S-C -b- L") == [(("C", "b^m"), ("L", "b^f"))]


def test_graph_nodes_are_ports_and_shafts_and_every_edge_is_rigid():
    a = assembled("M-S-B-C-L")
    ports = sum(len(i.definition.ports) for i in a.instances)
    shafts = sum(len(i.definition.shafts) for i in a.instances)
    assert a.graph.number_of_nodes() == ports + shafts
    carried = sum(len(s.ports) for i in a.instances for s in i.definition.shafts)
    assert a.graph.number_of_edges() == carried + len(a.connections)
    # the motor rotor and the spring input are one rigid piece (the chain joins M.a^m to S.a^f)
    assert nx.has_path(a.graph, ("shaft", "M", "rotor"), ("shaft", "S", "input"))


def test_values_with_units_are_si_and_sets_and_options_apply():
    a = assembled("M-S-L\nS: Spring(K = 0.2618 N*m/deg, phi_max = 10 deg)\nL: Link(a = rigid, L = 520 g*m^2)\n"
                  "option eps = 0.005 rad/s")
    assert a.instance("S").values["K"] == pytest.approx(0.2618 * 180 / math.pi, rel=1e-12)
    assert a.instance("S").values["phi_max"] == pytest.approx(math.radians(10), rel=1e-12)
    assert a.instance("L").values["L"] == pytest.approx(0.52, rel=1e-12)
    assert a.instance("L").variants == {"a": "rigid"}
    assert a.model_values["eps"] == 0.005 and a.model_values["g"] == 9.81
    cal = assembled("M-S-L\nL: Link(a = rigid)", "calibrated")
    assert cal.parameter_set == "calibrated"
    changed = {(i.name, k) for i in cal.instances for k, v in i.values.items()
               if v != assembled("M-S-L\nL: Link(a = rigid)").instance(i.name).values[k]}
    assert changed and {name for name, _ in changed} == {"L"}


def test_mode_lines_name_switch_sets():
    a = assembled("M-S-B-C-L\nmode HOLD = B\nmode BOTH = B + C")
    assert [(m.name, m.switches) for m in a.mode_names] == [("HOLD", frozenset("B")), ("BOTH", frozenset("BC"))]


@pytest.mark.parametrize(
    "text, cls, pos, fragment",
    [
        ("M-S-L\nS: Spring()\nS: Spring()", AssemblyError, (3, 1), "declared twice"),
        ("M-S-L\ns: Spring()", AssemblyError, (2, 1), "too short"),
        ("M-S-L\nX: Spring()", AssemblyError, (2, 1), "never used"),
        ("M-S-L\nS: Sprng()", UnknownModuleError, (2, 4), "did you mean 'Spring'"),
        ("M-S-L\nS: Spring(K = 15)", UnitError, (2, 15), "S.K needs a unit, e.g. `15 N*m/rad`"),
        ("M-S-L\nS: Spring(K = stiff)", UnitError, (2, 15), "needs a number with a unit"),
        ("M-S-L\nS: Spring(K = 15 kg)", UnitError, (2, 15), "has dimension"),
        ("M-S -b- L", UnknownPortError, (1, 5), "S (Spring) has no output b^m"),
        ("M-S-L\nS: Spring(K = -1 N*m/rad)", TestbedError, (2, 15), "K"),
        ("M-S-L\nS: Spring(input = c)", UnknownParameterError, (2, 19), "not an option"),
        ("M-S-L\nS: Spring(Kk = 1 N*m/rad)", UnknownParameterError, (2, 11), "did you mean 'K'"),
        ("M-S-L\noption gg = 1 m/s^2", UnknownParameterError, (2, 8), "unknown option 'gg'"),
        ("M-S-L\nM-S\nL: Link(a = rigid)", AssemblyError, (2, 1), "two motors: M1, M2"),
        ("S-L", AssemblyError, (1, 1), "no motor"),
        ("M-S-B-C-L\nmode X = S", AssemblyError, (2, 10), "not a switch"),
        ("M-S-B-C-L\nmode X = B\nmode Y = B", AssemblyError, (3, 6), "same switches as mode X"),
        ("M-S-B-C-L\nmode X = B\nmode X = C", AssemblyError, (3, 6), "named twice"),
        ("M-S-B-C-L\nconnect C.b -> L.b", PortMismatchError, (2, 1), "joined twice"),
        # the later value had silently won (S.K = 6 N*m/rad)
        ("M-S-L\nS: Spring(K = 5 N*m/rad, K = 6 N*m/rad)", InvalidValueError, (2, 26),
         "S.K is given twice in this declaration (first at a.tb:2:11)"),
        ("M-S-L\nL: Link(a = rigid, a = free)", InvalidValueError, (2, 20), "L.a is given twice"),
        ("M-S-B-C-L\noption eps = 0.005 rad/s\noption eps = 0.01 rad/s", InvalidValueError, (3, 8),
         "option eps is given twice (first at a.tb:2:8)"),
    ],
)
def test_each_diagnostic_has_its_class_and_position(text, cls, pos, fragment):
    with pytest.raises(TestbedError) as info:
        assembled(text)
    err = info.value
    assert isinstance(err, cls) and not isinstance(err, MultipleErrors), err.render()
    assert (err.pos.path, err.pos.line, err.pos.column) == ("a.tb", *pos), err.render()
    assert fragment in err.message


def test_every_diagnostic_of_a_step_is_collected_and_sorted():
    text = "M-S-X-L\nY: Sprng()\nZ: Spring()\nS: Spring()\nS: Link()"
    with pytest.raises(MultipleErrors) as info:
        assembled(text)
    errs = info.value.errors
    positions = [(e.pos.line, e.pos.column) for e in errs]
    assert positions == sorted(positions) and len(errs) == 4
    assert [type(e) for e in errs] == [UnknownModuleError, UnknownModuleError, AssemblyError, AssemblyError]
    assert "'X'" in errs[0].message and "'Sprng'" in errs[1].message
    rendered = info.value.render()
    assert rendered.count(": error: ") == 4 and rendered.index("a.tb:1:5") < rendered.index("a.tb:2:4")


def test_diagnostics_of_joins_motors_and_modes_come_together():
    with pytest.raises(MultipleErrors) as info:
        assembled("M-S-L-M\nmode X = S")
    assert [(type(e), e.pos.line, e.pos.column) for e in info.value.errors] == [
        (PortMismatchError, 1, 6), (AssemblyError, 1, 7), (AssemblyError, 2, 10)]
    assert "joins nothing" in info.value.errors[0].message and "two motors" in info.value.errors[1].message


def test_a_step_with_bad_input_is_not_run():
    # the unknown letter stops assembly before joins: no "joins nothing" about X
    with pytest.raises(UnknownModuleError) as info:
        assembled("M-X-L")
    assert "joins" not in info.value.render()
