"""Stage 3: `Assembly` -> `Bodies`: rigidly joined shafts become one lumped body.

Each body keeps its provenance (which parts make its inertia), its friction and
gravity sources; springs and switches are re-expressed between bodies (or a
body and the frame).  Degenerate assemblies (massless free bodies, undriven
links, short-circuited springs, switches acting on nothing) are diagnosed here.
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx

from testbed.compiler.assembly import Assembly, Instance
from testbed.errors import AssemblyError, Diagnostics
from testbed.model import MotorSource, Parameter, SwitchKind

Node = tuple[str, str, str]


@dataclass(frozen=True)
class Body:
    index: int
    name: str  # "m", "s", "l", "s2", ... -> inertia J_<name>
    coordinate: str  # "theta", "psi", "q", ...
    parts: tuple[str, ...]  # full parameter names of the inertias ("S.S_i")
    shafts: tuple[tuple[str, str], ...]  # (instance, shaft)
    frictions: tuple[tuple[str, str], ...]  # (coulomb, viscous) parameter names
    gravities: tuple[tuple[str, str], ...]  # (mass, com) parameter names
    is_motor: bool
    is_link: bool
    inertia_value: float
    reflected: tuple[tuple[str, str], ...] = ()  # (part, gear ratio param): rotor-side parts, times gear^2

    @property
    def inertia_expr(self) -> str:
        gear = dict(self.reflected)
        return " + ".join(f"{p}*{gear[p]}^2" if p in gear else p for p in self.parts) if self.parts else "0"


@dataclass(frozen=True)
class Spring:
    name: str  # instance name
    input: int  # body index
    output: int
    stiffness: str
    phi_max: str | None
    tau_max: str | None
    hysteresis: tuple[str, str, str] | None


@dataclass(frozen=True)
class Damper:
    """A viscous element between two bodies (library ``dampers:``)."""

    name: str  # instance name
    input: int  # body index
    output: int
    damping: str  # parameter name


@dataclass(frozen=True)
class Switch:
    name: str
    kind: SwitchKind
    bodies: tuple[int, ...]  # brake: (body,), clutch: (hub body, output body)
    delay_engage: str | None  # parameter names of the command-to-switch delays
    delay_release: str | None


@dataclass(frozen=True)
class Actuator:
    instance: str
    body: int
    source: MotorSource
    angle_limit: str | None
    velocity_limit: str | None
    torque_limit: str | None


@dataclass(frozen=True)
class Bodies:
    path: str
    bodies: tuple[Body, ...]  # motor body first, then chain order
    springs: tuple[Spring, ...]
    switches: tuple[Switch, ...]  # chain order
    actuator: Actuator
    parameters: tuple[Parameter, ...]
    link: int  # index of the (last) link body
    mode_names: dict[frozenset, str]
    parameter_set: str
    source: str = ""
    positions: dict = None  # instance name -> SourcePosition
    dampers: tuple[Damper, ...] = ()
    mode_positions: dict = None  # a mode name the file gives -> its position in the file


def _full(inst: Instance, param: str | None) -> str | None:
    return None if param is None else f"{inst.name}.{param}"


@dataclass
class _Components:
    """The connected components of the rigid graph that hold a shaft, and what each carries.

    Indexed by component number; `of` maps (instance, shaft) to its component.
    """

    nodes: list[set[Node]]
    of: dict[tuple[str, str], int]
    parts: dict[int, list[str]]  # inertia parameter names
    values: dict[int, float]  # their sum in the chosen parameter set
    frictions: dict[int, list]
    gravities: dict[int, list]
    is_link: dict[int, bool]
    attached: dict[int, list[str]]  # what makes a massless component a problem, for messages
    sort_key: dict[int, tuple]  # (instance order, shaft index) of its first shaft
    reflected: dict[int, list] = None  # (part, gear param) of rotor-side parts (a shaft with `gear`)


def lump(assembly: Assembly) -> Bodies:
    """Find the rigid bodies of an assembly.

    Each step collects its diagnostics; a step whose input has errors is not run,
    and the errors found so far are raised together, sorted by position.

    >>> from testbed.compiler.parser import parse
    >>> from testbed.compiler.library import load_library
    >>> from testbed.compiler.assembly import assemble
    >>> b = lump(assemble(parse("M-S-B-C-L"), load_library()))
    >>> [body.inertia_expr for body in b.bodies]
    ['M.M + S.S_i', 'S.S_o + S.T_i + S.T_o + B.B + C.C_i', 'L.L']
    """
    diags = Diagnostics(assembly.source)
    comps = _components(assembly)
    motor = next(i for i in assembly.instances if i.definition.actuator is not None)
    act = motor.definition.actuator
    motor_comp = comps.of[(motor.name, act.shaft)]

    keep = _check_components(assembly, comps, motor, motor_comp, diags)
    diags.check()
    bodies, index_of = _name_bodies(assembly, comps, keep, motor_comp)
    springs = _springs(assembly, comps, bodies, index_of, diags)
    dampers = _dampers(assembly, comps, bodies, index_of, diags)
    switches = _switches(assembly, comps, bodies, index_of, diags)
    diags.check()
    links = _check_links(assembly, bodies, springs, switches, motor, diags, dampers)
    diags.check()

    mode_names = {m.switches: m.name for m in assembly.mode_names}
    return Bodies(
        path=assembly.path,
        bodies=tuple(bodies),
        springs=tuple(springs),
        switches=tuple(switches),
        actuator=Actuator(motor.name, 0, act.source, _full(motor, act.angle_limit), _full(motor, act.velocity_limit), _full(motor, act.torque_limit)),
        parameters=tuple(_parameters(assembly)),
        link=links[-1],
        mode_names=mode_names,
        parameter_set=assembly.parameter_set,
        source=assembly.source,
        positions={i.name: i.pos for i in assembly.instances},
        dampers=tuple(dampers),
        mode_positions={m.name: m.pos for m in assembly.mode_names},
    )


# --- components and what is attached to each -------------------------------------

def _components(assembly: Assembly) -> _Components:
    """Rigidly joined shafts, with the inertias, frictions and gravity each one carries."""
    shaft_def = {
        (inst.name, s.name): (inst, s, k) for inst in assembly.instances for k, s in enumerate(inst.definition.shafts)
    }
    components = [c for c in nx.connected_components(assembly.graph) if any(n[0] == "shaft" for n in c)]
    comp_of: dict[tuple[str, str], int] = {}
    for ci, comp in enumerate(components):
        for node in comp:
            if node[0] == "shaft":
                comp_of[(node[1], node[2])] = ci
    count = range(len(components))
    c = _Components(
        nodes=components, of=comp_of, parts={ci: [] for ci in count}, values={ci: 0.0 for ci in count},
        frictions={ci: [] for ci in count}, gravities={ci: [] for ci in count},
        is_link={ci: False for ci in count}, attached={ci: [] for ci in count}, sort_key={},
        reflected={ci: [] for ci in count},
    )
    for (iname, sname), (inst, shaft, k) in shaft_def.items():
        ci = comp_of[(iname, sname)]
        key = (inst.order, k)
        c.sort_key[ci] = min(c.sort_key.get(ci, key), key)
        for part in shaft.parts:
            c.parts[ci].append(f"{iname}.{part}")
            ratio = inst.values[shaft.gear] if shaft.gear else 1.0
            c.values[ci] += inst.values[part] * ratio ** 2
            if shaft.gear:
                c.reflected[ci].append((f"{iname}.{part}", f"{iname}.{shaft.gear}"))
        if shaft.friction:
            c.frictions[ci].append((_full(inst, shaft.friction[0]), _full(inst, shaft.friction[1])))
            c.attached[ci].append(f"the friction of {iname}")
        if shaft.gravity:
            c.gravities[ci].append((_full(inst, shaft.gravity[0]), _full(inst, shaft.gravity[1])))
        if inst.definition.role == "link" and (shaft.parts or shaft.gravity):
            c.is_link[ci] = True
    for inst in assembly.instances:
        for sp in inst.definition.springs:
            c.attached[comp_of[(inst.name, sp.input)]].append(f"the input of spring {inst.name}")
            c.attached[comp_of[(inst.name, sp.output)]].append(f"the output of spring {inst.name}")
        for dp in inst.definition.dampers:
            c.attached[comp_of[(inst.name, dp.input)]].append(f"the input of damper {inst.name}")
            c.attached[comp_of[(inst.name, dp.output)]].append(f"the output of damper {inst.name}")
    return c


# --- diagnostics on components ----------------------------------------------------

def _check_components(assembly: Assembly, comps: _Components, motor: Instance, motor_comp: int,
                      diags: Diagnostics) -> list[int]:
    """The components that become bodies; a massless one that carries something is an error."""
    by_name = {i.name: i for i in assembly.instances}
    src = assembly.source
    act = motor.definition.actuator
    keep: list[int] = []
    for ci, comp in enumerate(comps.nodes):
        shafts = [f"{n[1]}.{n[2]}" for n in sorted((n for n in comp if n[0] == "shaft"), key=lambda n: (by_name[n[1]].order, n[2]))]
        switch_uses = [
            (inst, sw)
            for inst in assembly.instances
            for sw in inst.definition.switches
            if any(comps.of[(inst.name, s)] == ci for s in sw.shafts)
        ]
        massive = comps.values[ci] > 0.0
        if ci == motor_comp:
            if act.source == MotorSource.TORQUE and not massive:
                diags.add(
                    AssemblyError,
                    f"the motor body ({', '.join(shafts)}) has no inertia, which the torque-source motor needs; "
                    f"give {motor.name}.{motor.definition.shafts[0].parts[0] if motor.definition.shafts[0].parts else 'M'} a positive value",
                    motor.pos,
                )
            keep.append(ci)
            continue
        if massive:
            keep.append(ci)
            continue
        if comps.attached[ci]:
            inst = by_name[shafts[0].split(".")[0]]
            diags.add(
                AssemblyError,
                f"massless free body: {', '.join(shafts)} carries {', '.join(comps.attached[ci])} but has no inertia "
                f"(parts: {', '.join(comps.parts[ci]) or 'none'}); give it inertia or connect it to a body that has some",
                inst.pos,
            )
            continue
        if switch_uses:
            inst, sw = switch_uses[0]
            diags.append(AssemblyError(_acts_on_nothing(inst, sw, comp, by_name), inst.pos, src))
        # a bare stub (unconnected bearing): nothing to model
    return keep


def _acts_on_nothing(inst: Instance, sw, comp: set[Node], by_name: dict[str, Instance]) -> str:
    """Why a switch on a massless component moves nothing, and the variant that would fix it."""
    ports = [n for n in comp if n[0] == "port" and n[1] == inst.name]
    port_txt = ", ".join(f"{inst.name}.{p[2]}" for p in ports) or inst.name
    other = [(n[1], n[2]) for n in comp if n[0] == "port" and n[1] != inst.name]
    why = (
        f"{port_txt} is connected only to {', '.join(f'{a}.{b}' for a, b in other)}, a free-running bearing"
        if other
        else f"{port_txt} is not connected"
    )
    fixes = [f for a, b in other if (f := _variant_fix(by_name[a], b))]
    fix = (
        f"; to drive {other[0][0]} from it use {fixes[0]}"
        if fixes
        else "; connect it to a module input that carries inertia (e.g. put the clutch directly before the link)"
    )
    return f"{sw.kind} {inst.name} acts on nothing: {why}, so engaging it would move no mass{fix}, or remove {inst.name}"


# --- order and name bodies --------------------------------------------------------

def _name_bodies(assembly: Assembly, comps: _Components, keep: list[int],
                 motor_comp: int) -> tuple[list[Body], dict[int, int]]:
    """Motor body first, then chain order; named m, s, l (spring outputs, links) or r, numbered when repeated."""
    by_name = {i.name: i for i in assembly.instances}
    others = sorted((ci for ci in keep if ci != motor_comp), key=lambda ci: comps.sort_key[ci])
    ordered = [motor_comp] + others
    spring_outputs = {
        comps.of[(inst.name, sp.output)] for inst in assembly.instances for sp in inst.definition.springs
    }
    category = {}
    for ci in ordered:
        if ci == motor_comp:
            category[ci] = ("m", "theta")
        elif comps.is_link[ci]:
            category[ci] = ("l", "q")
        elif ci in spring_outputs:
            category[ci] = ("s", "psi")
        else:
            category[ci] = ("r", "chi")
    counts: dict[str, int] = {}
    for ci in ordered:
        counts[category[ci][0]] = counts.get(category[ci][0], 0) + 1
    seen: dict[str, int] = {}
    index_of = {}
    bodies = []
    for k, ci in enumerate(ordered):
        name, coord = category[ci]
        if counts[name] > 1:
            seen[name] = seen.get(name, 0) + 1
            name, coord = f"{name}{seen[name]}", f"{coord}{seen[name]}"
        index_of[ci] = k
        comp = comps.nodes[ci]
        bodies.append(
            Body(
                index=k,
                name=name,
                coordinate=coord,
                parts=tuple(sorted(comps.parts[ci], key=lambda p: (by_name[p.split(".")[0]].order,))),
                shafts=tuple(sorted(((n[1], n[2]) for n in comp if n[0] == "shaft"), key=lambda s: (by_name[s[0]].order, s[1]))),
                frictions=tuple(comps.frictions[ci]),
                gravities=tuple(comps.gravities[ci]),
                is_motor=ci == motor_comp,
                is_link=comps.is_link[ci],
                inertia_value=comps.values[ci],
                reflected=tuple(comps.reflected[ci]),
            )
        )
    return bodies, index_of


# --- springs and switches between bodies ------------------------------------------

def _ends(kind: str, inst, element, comps: _Components, bodies: list[Body], index_of: dict[int, int],
          diags: Diagnostics) -> tuple[int, int] | None:
    """The (input, output) bodies of a two-ended element (a spring or a damper), or None
    with a diagnostic when its ends are rigidly joined."""
    bi, bo = index_of[comps.of[(inst.name, element.input)]], index_of[comps.of[(inst.name, element.output)]]
    if bi == bo:
        diags.add(
            AssemblyError,
            f"{kind} {inst.name} is short-circuited: its input and output are rigidly joined "
            f"(both on body J_{bodies[bi].name}: {', '.join(f'{a}.{b}' for a, b in bodies[bi].shafts)})",
            inst.pos,
        )
        return None
    return bi, bo


def _springs(assembly: Assembly, comps: _Components, bodies: list[Body], index_of: dict[int, int],
             diags: Diagnostics) -> list[Spring]:
    """Every spring between two different bodies (one whose ends are rigidly joined is an error)."""
    springs = []
    for inst in assembly.instances:
        for sp in inst.definition.springs:
            ends = _ends("spring", inst, sp, comps, bodies, index_of, diags)
            if ends is not None:
                springs.append(
                    Spring(
                        inst.name, *ends, _full(inst, sp.stiffness), _full(inst, sp.deflection_limit),
                        _full(inst, sp.torque_limit),
                        tuple(_full(inst, h) for h in sp.hysteresis) if sp.hysteresis else None,
                    )
                )
    return springs


def _dampers(assembly: Assembly, comps: _Components, bodies: list[Body], index_of: dict[int, int],
             diags: Diagnostics) -> list[Damper]:
    """Every damper between two different bodies (one whose ends are rigidly joined is an error)."""
    dampers = []
    for inst in assembly.instances:
        for dp in inst.definition.dampers:
            ends = _ends("damper", inst, dp, comps, bodies, index_of, diags)
            if ends is not None:
                dampers.append(Damper(inst.name, *ends, _full(inst, dp.damping)))
    return dampers


def _switches(assembly: Assembly, comps: _Components, bodies: list[Body], index_of: dict[int, int],
              diags: Diagnostics) -> list[Switch]:
    """Every brake (body to frame) and clutch (body to body; one joining a body to itself is an error)."""
    switches = []
    for inst in assembly.instances:
        for sw in inst.definition.switches:
            bs = tuple(index_of[comps.of[(inst.name, s)]] for s in sw.shafts)
            if len(bs) == 2 and bs[0] == bs[1]:
                diags.add(
                    AssemblyError,
                    f"clutch {inst.name} joins body J_{bodies[bs[0]].name} to itself: its hub and its output "
                    f"are already rigidly connected ({', '.join(f'{a}.{b}' for a, b in bodies[bs[0]].shafts)}), "
                    f"so it can never be disengaged",
                    inst.pos,
                )
                continue
            switches.append(Switch(inst.name, sw.kind, bs, _full(inst, sw.delay_engage), _full(inst, sw.delay_release)))
    return switches


# --- the link must be reachable from the motor ------------------------------------

def _check_links(assembly: Assembly, bodies: list[Body], springs: list[Spring], switches: list[Switch],
                 motor: Instance, diags: Diagnostics, dampers: list[Damper] = ()) -> list[int]:
    """The link bodies; each must be driven by the motor through springs, dampers or clutches."""
    by_name = {i.name: i for i in assembly.instances}
    act = motor.definition.actuator
    links = [b.index for b in bodies if b.is_link]
    if not links:
        diags.add(
            AssemblyError,
            "no link: the configuration needs an L (Link) whose velocity the launch maximizes, e.g. `M-S-L`",
            assembly.instances[-1].pos,
        )
        return links
    link_insts = [by_name[i] for li in links for i in dict.fromkeys(i for i, _ in bodies[li].shafts)
                  if by_name[i].definition.role == "link"]
    if len(link_insts) > 1:  # the launch maximizes one link's velocity: it had silently been the last one's
        first, second = link_insts[0], link_insts[1]
        diags.add(
            AssemblyError,
            f"two links: {first.name} (at {first.pos}) and {second.name}; a chain has exactly one link, whose "
            f"velocity the launch maximizes: remove one, or put each in a joint of its own "
            f"(`joint NAME: M-S-L`, an arm)",
            second.pos,
        )
        return links
    reach = nx.Graph()
    reach.add_nodes_from(range(len(bodies)))
    for sp in springs:
        reach.add_edge(sp.input, sp.output)
    for dp in dampers:  # a damper transmits torque too
        reach.add_edge(dp.input, dp.output)
    for sw in switches:
        if sw.kind == SwitchKind.CLUTCH:
            reach.add_edge(*sw.bodies)
    for li in links:
        if li == 0 and act.source == MotorSource.VELOCITY:
            link_inst = next(i for i, _ in bodies[0].shafts if by_name[i].definition.role == "link")
            diags.add(
                AssemblyError,
                f"link {link_inst} is rigidly joined to the motor body ({bodies[0].inertia_expr}), so with the "
                f"velocity-source motor its velocity is simply u; put a spring between them (e.g. M-S-L) "
                f"or use `{motor.name}: Motor(source = torque)`",
                by_name[link_inst].pos,
            )
        elif not nx.has_path(reach, 0, li):
            diags.append(_undriven(assembly, bodies[li]))
    return links


def _parameters(assembly: Assembly) -> list[Parameter]:
    """The parameter vector p: every instance's parameters in chain order, then the model's."""
    parameters = []
    for inst in assembly.instances:
        for pname, spec in inst.type.parameters.items():
            parameters.append(Parameter(f"{inst.name}.{pname}", inst.values[pname], spec.unit, spec.doc,
                                        spec.min, spec.min_exclusive))
    for pname, spec in assembly.library.model_parameters.items():
        parameters.append(Parameter(f"model.{pname}", assembly.model_values[pname], spec.unit, spec.doc,
                                    spec.min, spec.min_exclusive))
    return parameters


def _undriven(assembly: Assembly, body: Body) -> AssemblyError:
    """Explain why the motor can never drive a link body, with the fix if it is the bearing."""
    link_inst = next(assembly.instance(i) for i, _ in body.shafts if assembly.instance(i).definition.role == "link")
    msg = f"link {link_inst.name} can never be driven by the motor: no spring or clutch path leads from the motor to it"
    hint = ""
    variant = link_inst.type.variants.get("a")
    bearing_ports = [p for p in link_inst.definition.ports if not any(p in s.ports for s in link_inst.definition.shafts)]
    fed = [
        (c.source, p) for c in assembly.connections for p in bearing_ports if c.target == (link_inst.name, p)
    ]
    if fed:
        (src_inst, src_port), port = fed[0]
        hint = (
            f". {link_inst.name}.{port} is a free-running bearing"
            + (f" (the '{link_inst.variants.get('a', variant.default)}' assembly)" if variant else "")
            + f", so the shaft from {src_inst}.{src_port} does not turn the link"
        )
        fix = _variant_fix(link_inst, port)
        if fix:
            hint += f"; to drive it from there use {fix}"
    else:
        driven_ports = [p for s in link_inst.definition.shafts for p in s.ports]
        hint = f". Nothing that moves is connected to {', '.join(f'{link_inst.name}.{p}' for p in driven_ports)}"
    return AssemblyError(msg + hint, link_inst.pos, assembly.source)


def _variant_fix(inst: Instance, port: str) -> str | None:
    """A variant choice of `inst` under which `port` carries a shaft with inertia, as .tb text."""
    for vname, variant in inst.type.variants.items():
        for option in variant.options:
            if option == inst.variants.get(vname, variant.default):
                continue
            definition = inst.type.resolve({**inst.variants, vname: option})
            if any(port in s.ports and (s.parts or s.gravity) for s in definition.shafts):
                return f"`{inst.name}: {inst.type.name}({vname} = {option})`"
    return None
