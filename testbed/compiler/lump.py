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
from testbed.errors import AssemblyError
from testbed.model import Parameter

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
    kind: str  # "brake" | "clutch"
    bodies: tuple[int, ...]  # brake: (body,), clutch: (hub body, output body)
    delay: str | None


@dataclass(frozen=True)
class Actuator:
    instance: str
    body: int
    source: str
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


def _full(inst: Instance, param: str | None) -> str | None:
    return None if param is None else f"{inst.name}.{param}"


def lump(assembly: Assembly) -> Bodies:
    """Find the rigid bodies of an assembly.

    >>> from testbed.compiler.parser import parse
    >>> from testbed.compiler.library import load_library
    >>> from testbed.compiler.assembly import assemble
    >>> b = lump(assemble(parse("M-S-B-C-L"), load_library()))
    >>> [body.inertia_expr for body in b.bodies]
    ['M.M + S.S_i', 'S.S_o + S.T_i + S.T_o + B.B + C.C_i', 'L.L']
    """
    by_name = {i.name: i for i in assembly.instances}
    src = assembly.source
    shaft_def = {
        (inst.name, s.name): (inst, s, k) for inst in assembly.instances for k, s in enumerate(inst.definition.shafts)
    }
    components = [c for c in nx.connected_components(assembly.graph) if any(n[0] == "shaft" for n in c)]
    comp_of: dict[tuple[str, str], int] = {}
    for ci, comp in enumerate(components):
        for node in comp:
            if node[0] == "shaft":
                comp_of[(node[1], node[2])] = ci

    motor = next(i for i in assembly.instances if i.definition.actuator is not None)
    act = motor.definition.actuator
    motor_comp = comp_of[(motor.name, act.shaft)]

    # what is attached to each component
    parts: dict[int, list[str]] = {ci: [] for ci in range(len(components))}
    values: dict[int, float] = {ci: 0.0 for ci in range(len(components))}
    frictions: dict[int, list] = {ci: [] for ci in range(len(components))}
    gravities: dict[int, list] = {ci: [] for ci in range(len(components))}
    is_link: dict[int, bool] = {ci: False for ci in range(len(components))}
    attached: dict[int, list[str]] = {ci: [] for ci in range(len(components))}
    sort_key: dict[int, tuple] = {}
    reflected: dict[int, list] = {ci: [] for ci in range(len(components))}
    for (iname, sname), (inst, shaft, k) in shaft_def.items():
        ci = comp_of[(iname, sname)]
        key = (inst.order, k)
        sort_key[ci] = min(sort_key.get(ci, key), key)
        for part in shaft.parts:
            parts[ci].append(f"{iname}.{part}")
            ratio = inst.values[shaft.gear] if shaft.gear else 1.0
            values[ci] += inst.values[part] * ratio ** 2
            if shaft.gear:
                reflected[ci].append((f"{iname}.{part}", f"{iname}.{shaft.gear}"))
        if shaft.friction:
            frictions[ci].append((_full(inst, shaft.friction[0]), _full(inst, shaft.friction[1])))
            attached[ci].append(f"the friction of {iname}")
        if shaft.gravity:
            gravities[ci].append((_full(inst, shaft.gravity[0]), _full(inst, shaft.gravity[1])))
        if inst.definition.role == "link" and (shaft.parts or shaft.gravity):
            is_link[ci] = True
    for inst in assembly.instances:
        for sp in inst.definition.springs:
            attached[comp_of[(inst.name, sp.input)]].append(f"the input of spring {inst.name}")
            attached[comp_of[(inst.name, sp.output)]].append(f"the output of spring {inst.name}")
        for dp in inst.definition.dampers:
            attached[comp_of[(inst.name, dp.input)]].append(f"the input of damper {inst.name}")
            attached[comp_of[(inst.name, dp.output)]].append(f"the output of damper {inst.name}")

    # --- diagnostics on components ------------------------------------------
    keep: list[int] = []
    for ci, comp in enumerate(components):
        shafts = [f"{n[1]}.{n[2]}" for n in sorted((n for n in comp if n[0] == "shaft"), key=lambda n: (by_name[n[1]].order, n[2]))]
        switch_uses = [
            (inst, sw)
            for inst in assembly.instances
            for sw in inst.definition.switches
            if any(comp_of[(inst.name, s)] == ci for s in sw.shafts)
        ]
        massive = values[ci] > 0.0
        if ci == motor_comp:
            if act.source == "torque" and not massive:
                raise AssemblyError(
                    f"the motor body ({', '.join(shafts)}) has no inertia, which the torque-source motor needs; "
                    f"give {motor.name}.{motor.definition.shafts[0].parts[0] if motor.definition.shafts[0].parts else 'M'} a positive value",
                    motor.pos, src,
                )
            keep.append(ci)
            continue
        if massive:
            keep.append(ci)
            continue
        if attached[ci]:
            inst = by_name[shafts[0].split(".")[0]]
            raise AssemblyError(
                f"massless free body: {', '.join(shafts)} carries {', '.join(attached[ci])} but has no inertia "
                f"(parts: {', '.join(parts[ci]) or 'none'}); give it inertia or connect it to a body that has some",
                inst.pos, src,
            )
        if switch_uses:
            inst, sw = switch_uses[0]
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
            raise AssemblyError(
                f"{sw.kind} {inst.name} acts on nothing: {why}, so engaging it would move no mass{fix}, "
                f"or remove {inst.name}",
                inst.pos, src,
            )
        # a bare stub (unconnected bearing): nothing to model

    # --- order and name bodies ----------------------------------------------
    others = sorted((ci for ci in keep if ci != motor_comp), key=lambda ci: sort_key[ci])
    ordered = [motor_comp] + others
    spring_outputs = {
        comp_of[(inst.name, sp.output)] for inst in assembly.instances for sp in inst.definition.springs
    }
    category = {}
    for ci in ordered:
        if ci == motor_comp:
            category[ci] = ("m", "theta")
        elif is_link[ci]:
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
        comp = components[ci]
        bodies.append(
            Body(
                index=k,
                name=name,
                coordinate=coord,
                parts=tuple(sorted(parts[ci], key=lambda p: (by_name[p.split(".")[0]].order,))),
                shafts=tuple(sorted(((n[1], n[2]) for n in comp if n[0] == "shaft"), key=lambda s: (by_name[s[0]].order, s[1]))),
                frictions=tuple(frictions[ci]),
                gravities=tuple(gravities[ci]),
                is_motor=ci == motor_comp,
                is_link=is_link[ci],
                inertia_value=values[ci],
                reflected=tuple(reflected[ci]),
            )
        )

    # --- springs and switches between bodies --------------------------------
    springs = []
    for inst in assembly.instances:
        for sp in inst.definition.springs:
            bi, bo = index_of[comp_of[(inst.name, sp.input)]], index_of[comp_of[(inst.name, sp.output)]]
            if bi == bo:
                raise AssemblyError(
                    f"spring {inst.name} is short-circuited: its input and output are rigidly joined "
                    f"(both on body J_{bodies[bi].name}: {', '.join(f'{a}.{b}' for a, b in bodies[bi].shafts)})",
                    inst.pos, src,
                )
            springs.append(
                Spring(
                    inst.name, bi, bo, _full(inst, sp.stiffness), _full(inst, sp.deflection_limit),
                    _full(inst, sp.torque_limit), tuple(_full(inst, h) for h in sp.hysteresis) if sp.hysteresis else None,
                )
            )
    dampers = []
    for inst in assembly.instances:
        for dp in inst.definition.dampers:
            bi, bo = index_of[comp_of[(inst.name, dp.input)]], index_of[comp_of[(inst.name, dp.output)]]
            if bi == bo:
                raise AssemblyError(
                    f"damper {inst.name} is short-circuited: its input and output are rigidly joined "
                    f"(both on body J_{bodies[bi].name}: {', '.join(f'{a}.{b}' for a, b in bodies[bi].shafts)})",
                    inst.pos, src,
                )
            dampers.append(Damper(inst.name, bi, bo, _full(inst, dp.damping)))
    switches = []
    for inst in assembly.instances:
        for sw in inst.definition.switches:
            bs = tuple(index_of[comp_of[(inst.name, s)]] for s in sw.shafts)
            if len(bs) == 2 and bs[0] == bs[1]:
                raise AssemblyError(
                    f"clutch {inst.name} joins body J_{bodies[bs[0]].name} to itself: its hub and its output "
                    f"are already rigidly connected ({', '.join(f'{a}.{b}' for a, b in bodies[bs[0]].shafts)}), "
                    f"so it can never be disengaged",
                    inst.pos, src,
                )
            switches.append(Switch(inst.name, sw.kind, bs, _full(inst, sw.delay)))

    # --- the link must be reachable from the motor --------------------------
    links = [b.index for b in bodies if b.is_link]
    if not links:
        raise AssemblyError(
            "no link: the configuration needs an L (Link) whose velocity the launch maximizes, e.g. `M-S-L`",
            assembly.instances[-1].pos, src,
        )
    reach = nx.Graph()
    reach.add_nodes_from(range(len(bodies)))
    for sp in springs:
        reach.add_edge(sp.input, sp.output)
    for dp in dampers:  # a damper transmits torque too
        reach.add_edge(dp.input, dp.output)
    for sw in switches:
        if sw.kind == "clutch":
            reach.add_edge(*sw.bodies)
    for li in links:
        if li == 0 and act.source == "velocity":
            link_inst = next(i for i, _ in bodies[0].shafts if by_name[i].definition.role == "link")
            raise AssemblyError(
                f"link {link_inst} is rigidly joined to the motor body ({bodies[0].inertia_expr}), so with the "
                f"velocity-source motor its velocity is simply u; put a spring between them (e.g. M-S-L) "
                f"or use `{motor.name}: Motor(source = torque)`",
                by_name[link_inst].pos, src,
            )
        if not nx.has_path(reach, 0, li):
            raise _undriven(assembly, bodies[li])

    parameters = []
    for inst in assembly.instances:
        for pname, spec in inst.type.parameters.items():
            parameters.append(Parameter(f"{inst.name}.{pname}", inst.values[pname], spec.unit, spec.doc))
    for pname, spec in assembly.library.model_parameters.items():
        parameters.append(Parameter(f"model.{pname}", assembly.model_values[pname], spec.unit, spec.doc))

    mode_names = {m.switches: m.name for m in assembly.mode_names}
    return Bodies(
        path=assembly.path,
        bodies=tuple(bodies),
        springs=tuple(springs),
        switches=tuple(switches),
        actuator=Actuator(motor.name, 0, act.source, _full(motor, act.angle_limit), _full(motor, act.velocity_limit), _full(motor, act.torque_limit)),
        parameters=tuple(parameters),
        link=links[-1],
        mode_names=mode_names,
        parameter_set=assembly.parameter_set,
        source=assembly.source,
        positions={i.name: i.pos for i in assembly.instances},
        dampers=tuple(dampers),
    )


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
