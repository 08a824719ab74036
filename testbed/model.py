"""The compiled model: what `emit` hands to the optimizer and writes to disk.

A `CasadiModel` is plain data plus CasADi Functions.  Everything downstream
(`testbed.optimal`, the sequences, studies, reports and the CLI) reads the model
only through this module.  `CasadiModel.save` writes it to a folder and
`load_model` reads it back without the parser or sympy (pymoca's
save_model/load_model); worker processes load, they do not recompile.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import casadi as ca
import numpy as np

from testbed.errors import InvalidValueError, RequestError, UnknownModeError, UnknownParameterError, suggest

#: version of the model.json layout; `load_model` refuses any other
FORMAT_VERSION = 1


class MotorSource(str, Enum):
    """What the motor imposes on its body: a velocity (u = θ̇) or a torque (u = τ_m).

    A `str`, so that JSON output and comparisons with the bare strings stay as they were:

    >>> MotorSource("torque") == "torque", f"{MotorSource.VELOCITY}-source", json.dumps(MotorSource.TORQUE)
    (True, 'velocity-source', '"torque"')
    """

    VELOCITY = "velocity"
    TORQUE = "torque"

    def __str__(self) -> str:
        return self.value


class SwitchKind(str, Enum):
    """A brake holds a body to the frame; a clutch joins two bodies.

    >>> SwitchKind("brake") is SwitchKind.BRAKE, f"{SwitchKind.CLUTCH}"
    (True, 'clutch')
    """

    BRAKE = "brake"
    CLUTCH = "clutch"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class Parameter:
    """One entry of the parameter vector p."""

    name: str  # "<instance>.<param>", e.g. "S.K"
    value: float  # SI magnitude in the chosen parameter set
    unit: str  # SI unit string, e.g. "N*m/rad"
    doc: str = ""
    min: float | None = None  # the library's admissible range: value >= min ...
    min_exclusive: float | None = None  # ... and value > min_exclusive (an inertia, a stiffness)

    def refusal(self, value: float) -> str | None:
        """Why `value` is not admissible for this parameter (None if it is), as the compiler
        checks a parameter set's values (`range_refusal`).

        >>> Parameter("S.K", 5.0, "N*m/rad", min_exclusive=0.0).refusal(-5.0)
        'S.K = -5 N*m/rad: must be > 0 N*m/rad'
        """
        why = range_refusal(value, self.unit, self.min, self.min_exclusive)
        if why is None:
            return None
        return f"{self.name} = {value}: {why}" if not math.isfinite(value) else \
            f"{self.name} = {value:g} {self.unit}: {why}"


def range_refusal(value: float, unit: str, min: float | None = None, min_exclusive: float | None = None) -> str | None:
    """``must be finite`` / ``must be >= MIN UNIT`` / ``must be > MIN UNIT`` for a value out of a
    library parameter's admissible range, None inside it (the compiler's check of a parameter
    set and `Parameter.refusal` of an override say the same).

    >>> range_refusal(-1.0, "kg*m^2", min=0.0)
    'must be >= 0 kg*m^2'
    """
    if not math.isfinite(value):
        return "must be finite"
    if min is not None and value < min:
        return f"must be >= {min:g} {unit}"
    if min_exclusive is not None and value <= min_exclusive:
        return f"must be > {min_exclusive:g} {unit}"
    return None


@dataclass(frozen=True)
class BodyInfo:
    name: str  # "m", "s", "l", "s2", ...
    coordinate: str  # "theta", "psi", "q", ...
    parts: tuple[str, ...]  # provenance: "S.S_i", ...
    inertia: float  # value in the chosen parameter set
    inertia_expr: str  # e.g. "M.M + S.S_i"


@dataclass(frozen=True)
class SpringInfo:
    name: str  # instance name of the module holding the spring
    input_body: str
    output_body: str
    phi_max: str | None  # parameter name of the deflection limit
    tau_max: str | None  # parameter name of the torque limit


@dataclass(frozen=True)
class SwitchInfo:
    name: str  # instance name ("B", "C", ...)
    kind: SwitchKind
    bodies: tuple[str, ...]  # one body (brake: body to frame) or two (clutch)
    delay_engage: str | None  # parameter name of the delay from an engage command to engagement
    delay_release: str | None = None  # ... from a release command to release


@dataclass(frozen=True)
class ModeInfo:
    name: str  # "DEC", "SEA", ...
    engaged: tuple[str, ...]  # names of engaged switches
    constraint_matrix: tuple[tuple[int, ...], ...]  # reduced C_p over xi (rows)
    motor_locked: bool = False  # velocity-source motor held by a brake: u must be 0
    dropped_rows: tuple[str, ...] = ()  # redundant rows removed, human readable
    link_held: bool = False  # the link is held by the frame (its velocity is 0)
    link_driven: bool = True  # a spring/clutch path joins the motor to the link


@dataclass
class CasadiModel:
    """Hybrid model of one configuration.

    State x = [theta, xi..., xi_dot...] (+ [theta_dot] after theta for the
    torque-source motor, + hysteresis states h at the end); control u = theta_dot
    (velocity source) or tau_m (torque source).

    Functions (all take p, the full parameter vector):
      f_<MODE>(x, u, p) -> xdot
      lambda_<MODE>(x, u, p) -> constraint torques (one per row of C_p)
      g_<MODE>(x, p) -> x_plus      reset on entering MODE (plastic impact)
      outputs(x, u, p) -> [phi (n_springs), tau_s (n_springs), E_kin, E_pot]
      power(x, u, p) -> [P_motor, P_friction]   for the energy audit
    """

    name: str
    source: str  # source file
    motor_source: MotorSource
    state_names: list[str]
    control_names: list[str]
    parameters: list[Parameter]
    bodies: list[BodyInfo]
    springs: list[SpringInfo]
    switches: list[SwitchInfo]
    modes: list[ModeInfo]
    functions: dict[str, ca.Function]
    limits: dict[str, str]  # "theta", "u" -> parameter name holding the bound
    link_velocity_index: int  # index in x of the (last) link body's velocity
    link_angle_index: int
    options: dict = field(default_factory=dict)

    # --- convenience -------------------------------------------------------
    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.control_names)

    @property
    def n_params(self) -> int:
        """Length of the parameter vector p."""
        return len(self.parameters)

    @property
    def param_names(self) -> list[str]:
        return [p.name for p in self.parameters]

    @property
    def mode_names(self) -> list[str]:
        return [m.name for m in self.modes]

    def p0(self, **overrides: float) -> np.ndarray:
        """Parameter vector of the chosen set, with optional overrides by name
        (``model.p0(**{"S.K": 20.0})``)."""
        values = np.array([p.value for p in self.parameters], dtype=float)
        index = {n: i for i, n in enumerate(self.param_names)}
        for key, val in overrides.items():
            if key not in index:
                raise UnknownParameterError(
                    f"model has no parameter {key!r}{suggest(key, index)}"
                )
            try:
                val = float(val)
            except (TypeError, ValueError):
                raise InvalidValueError(f"{key} must be a number (in {self.parameters[index[key]].unit or 'SI units'}), "
                                        f"got {val!r}") from None
            values[index[key]] = val
            refusal = self.parameters[index[key]].refusal(val)
            if refusal:  # a negative inertia or stiffness had been solved as given, a NaN failed in Ipopt
                raise InvalidValueError(refusal)
        if overrides:
            self.check_inertias(values, set(overrides))
        return values

    def check_inertias(self, values: np.ndarray, changed: set | None = None) -> None:
        """`InvalidValueError` where overrides leave a body without inertia (its parts all 0), as
        the compiler refuses a massless free body: ``L.L = 0`` had been solved as given, and Ipopt
        met NaNs in every evaluation.  The velocity-source motor's body may be massless (its
        velocity is the command); the torque-source motor's may not.  `changed`: the parameters
        given (the bodies with one of them are checked; None: every body)."""
        index = {n: i for i, n in enumerate(self.param_names)}
        changed = set(self.param_names) if changed is None else changed
        for ib, body in enumerate(self.bodies):
            terms = [t.strip() for t in body.inertia_expr.split("+")]
            parts = [t.split("*")[0] for t in terms]
            if not changed.intersection(parts) or any(p not in index for p in parts):
                continue
            motor = body.coordinate == "theta" or body.coordinate.endswith(".theta")
            if motor and self.motor_source == MotorSource.VELOCITY:
                continue
            total = 0.0
            for term, part in zip(terms, parts):
                gear = term.split("*", 1)[1].removesuffix("^2") if "*" in term else None
                total += values[index[part]] * (values[index[gear]] ** 2 if gear in index else 1.0)
            if total <= 0.0:
                given = ", ".join(f"{p} = {values[index[p]]:g} {self.parameters[index[p]].unit}".rstrip()
                                  for p in parts if p in changed)
                raise InvalidValueError(
                    f"{given} leaves body J_{body.name} ({body.inertia_expr}) without inertia: a massless "
                    f"{'motor body, which the torque-source motor cannot drive' if motor else 'free body'}; "
                    f"give one of its parts a positive value")

    def param_index(self, name: str) -> int:
        """Position of the parameter `name` in ``p`` (`UnknownParameterError` if there is none)."""
        try:
            return self.param_names.index(name)
        except ValueError:
            raise UnknownParameterError(f"model has no parameter {name!r}{suggest(name, self.param_names)}") from None

    def mode(self, name: str) -> ModeInfo:
        for m in self.modes:
            if m.name == name:
                return m
        arm = self.options.get("arm") or {}
        sep = arm.get("mode_separator", "|")
        if arm and sep not in str(name):  # a single joint's mode name given to an arm
            joints = sep.join(j["name"] for j in arm["joints"])
            raise UnknownModeError(
                f"no mode named {name!r}: an arm's modes name every joint's mode, {joints} (e.g. "
                f"{self.mode_names[-1]}); valid modes: {', '.join(self.mode_names)}; `testbed throw` takes a "
                f"sequence per joint")
        raise UnknownModeError(
            f"no mode named {name!r}{suggest(name, self.mode_names)}; "
            f"valid modes: {', '.join(self.mode_names)}"
        )

    def f(self, mode: str) -> ca.Function:
        return self.functions[f"f_{self.mode(mode).name}"]

    def g(self, mode: str) -> ca.Function:
        return self.functions[f"g_{self.mode(mode).name}"]

    def lam(self, mode: str) -> ca.Function:
        return self.functions[f"lambda_{self.mode(mode).name}"]

    # --- persistence -------------------------------------------------------
    def description(self) -> dict:
        """JSON-ready description (what `model.json` holds)."""
        return {
            "format_version": FORMAT_VERSION,
            "name": self.name,
            "source": self.source,
            "motor_source": self.motor_source,
            "states": self.state_names,
            "controls": self.control_names,
            "parameters": [
                {"name": p.name, "value": p.value, "unit": p.unit, "doc": p.doc,
                 **{k: getattr(p, k) for k in ("min", "min_exclusive") if getattr(p, k) is not None}}
                for p in self.parameters
            ],
            "bodies": [
                {
                    "name": b.name,
                    "coordinate": b.coordinate,
                    "parts": list(b.parts),
                    "inertia": b.inertia,
                    "inertia_expr": b.inertia_expr,
                }
                for b in self.bodies
            ],
            "springs": [
                {
                    "name": s.name,
                    "input_body": s.input_body,
                    "output_body": s.output_body,
                    "phi_max": s.phi_max,
                    "tau_max": s.tau_max,
                }
                for s in self.springs
            ],
            "switches": [
                {"name": s.name, "kind": s.kind, "bodies": list(s.bodies),
                 "delay_engage": s.delay_engage, "delay_release": s.delay_release}
                for s in self.switches
            ],
            "modes": [
                {
                    "name": m.name,
                    "engaged": list(m.engaged),
                    "constraint_matrix": [list(r) for r in m.constraint_matrix],
                    "motor_locked": m.motor_locked,
                    "dropped_rows": list(m.dropped_rows),
                    "link_held": m.link_held,
                    "link_driven": m.link_driven,
                }
                for m in self.modes
            ],
            "limits": self.limits,
            "link_velocity_index": self.link_velocity_index,
            "link_angle_index": self.link_angle_index,
            "options": self.options,
            "functions": {
                name: {
                    "inputs": [fn.name_in(i) for i in range(fn.n_in())],
                    "outputs": [fn.name_out(i) for i in range(fn.n_out())],
                }
                for name, fn in sorted(self.functions.items())
            },
        }

    def to_json(self) -> str:
        return json.dumps(self.description(), indent=2, sort_keys=False) + "\n"

    def save(self, directory: str | Path) -> list[Path]:
        """Write model.json and one `<name>.casadi` per Function (`function_file`); return paths."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        written = [out / "model.json"]
        written[0].write_text(self.to_json())
        for name, fn in sorted(self.functions.items()):
            path = out / function_file(name)
            fn.save(str(path))
            written.append(path)
        return written

    def saved_copy(self) -> Path:
        """A folder holding this model (written once per process), for workers to `load_model`."""
        cached = self.__dict__.get("_saved_copy")
        if cached is None or not (Path(cached) / "model.json").is_file():
            folder = Path(tempfile.mkdtemp(prefix="testbed-model-"))
            self.save(folder)
            self.__dict__["_saved_copy"] = cached = folder
        return Path(cached)


def function_file(name: str) -> str:
    """The file a model's Function `name` is saved in: ``f_BRK.casadi``; an arm's product mode
    ``BRK|SEA`` as ``f_BRK+SEA.casadi`` (a ``|`` in a file name is a shell pipe, and Windows
    refuses it).

    >>> function_file("f_SEA"), function_file("g_BRK|SEA")
    ('f_SEA.casadi', 'g_BRK+SEA.casadi')
    """
    return name.replace("|", "+") + ".casadi"


def load_model(directory: str | Path) -> CasadiModel:
    """Read back what `CasadiModel.save` (``testbed compile -o DIR``) wrote.

    Needs neither the parser nor sympy: the description comes from
    ``model.json`` and each Function from its ``<name>.casadi`` file.

    Raises
    ------
    RequestError
        The folder has no readable model.json, its format version is not
        this testbed's, or a Function file is missing.

    Examples
    --------
    >>> import tempfile, testbed
    >>> m = testbed.compile_text("M-S-B-C-L")
    >>> folder = tempfile.mkdtemp()
    >>> _ = m.save(folder)
    >>> testbed.load_model(folder).mode_names
    ['DEC', 'SEA', 'STG', 'BRK']
    """
    folder = Path(directory)
    try:
        d = json.loads((folder / "model.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RequestError(f"cannot load a model from {str(folder)!r}: {exc}") from None
    version = d.get("format_version") if isinstance(d, dict) else None
    if version != FORMAT_VERSION:
        raise RequestError(
            f"{folder / 'model.json'}: model format version {version!r}, this testbed reads version "
            f"{FORMAT_VERSION}; recompile the .tb file with `testbed compile FILE -o {folder}`"
        )
    try:
        return _from_description(d, folder)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # hand-edited or truncated files
        raise RequestError(f"{folder / 'model.json'}: malformed model description "
                           f"({type(exc).__name__}: {exc}); recompile the .tb file") from None


def _from_description(d: dict, folder: Path) -> CasadiModel:
    functions = {}
    for name in d["functions"]:
        path = folder / function_file(name)
        if not path.is_file() and (folder / f"{name}.casadi").is_file():  # written before `function_file`
            path = folder / f"{name}.casadi"
        if not path.is_file():
            raise RequestError(f"cannot load a model from {str(folder)!r}: {path.name} is missing")
        functions[name] = ca.Function.load(str(path))
    return CasadiModel(
        name=d["name"],
        source=d["source"],
        motor_source=MotorSource(d["motor_source"]),
        state_names=list(d["states"]),
        control_names=list(d["controls"]),
        parameters=[Parameter(p["name"], float(p["value"]), p["unit"], p.get("doc", ""), p.get("min"),
                              p.get("min_exclusive")) for p in d["parameters"]],
        bodies=[BodyInfo(b["name"], b["coordinate"], tuple(b["parts"]), float(b["inertia"]), b["inertia_expr"])
                for b in d["bodies"]],
        springs=[SpringInfo(s["name"], s["input_body"], s["output_body"], s["phi_max"], s["tau_max"])
                 for s in d["springs"]],
        switches=[SwitchInfo(s["name"], SwitchKind(s["kind"]), tuple(s["bodies"]), s.get("delay_engage", s.get("delay")),
                             s.get("delay_release", s.get("delay"))) for s in d["switches"]],
        modes=[ModeInfo(m["name"], tuple(m["engaged"]), tuple(tuple(r) for r in m["constraint_matrix"]),
                        m["motor_locked"], tuple(m["dropped_rows"]), m["link_held"], m["link_driven"])
               for m in d["modes"]],
        functions=functions,
        limits=dict(d["limits"]),
        link_velocity_index=int(d["link_velocity_index"]),
        link_angle_index=int(d["link_angle_index"]),
        options=dict(d["options"]),
    )
