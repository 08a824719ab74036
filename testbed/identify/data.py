"""Measured runs in: a run log (CSV or MATLAB .mat) -> a checked `Run` in SI units.

A run log holds the time, the commands that were sent (the motor command ``u``
or ``tau_m``, and ``cmd_<switch>`` 0/1 for every switch) and any subset of the
measured channels: the states by name (``theta``, ``psi``, ``q``, ``q_dot``,
...), ``phi_<spring>`` and ``tau_s_<spring>``.  testbed's own column names are
understood as they are, with or without a unit in brackets (``q [rad]``,
``tau_s_S [N*m]``) and with ``#`` comment lines at the top; other names are
mapped with ``--columns q=link_angle,tau_s_S=torque`` (`parse_columns`), where
a ``[unit]`` after the file's name overrides the header's.  Values are converted
to SI with pint.  Nothing is resampled: a log whose sampling rate is far from
the commands' own (the controller's 1 kHz unless told otherwise) is refused.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from testbed.errors import DataError, RequestError, suggest
from testbed.model import CasadiModel, MotorSource

__all__ = ["Run", "parse_columns", "channels_of", "read_run", "write_run", "check_run_output", "CONTROLLER_RATE"]

#: the rate at which the hardware's controller sends commands (paper Sec. III-B, EtherCAT)
CONTROLLER_RATE = 1000.0
#: relative deviation of the log's sampling rate from the commands' rate that is refused
RATE_TOLERANCE = 0.05

_HEADER_RE = re.compile(r"^\s*([^\[\]]*?)\s*(?:\[([^\]]*)\])?\s*$")


@dataclass
class Run:
    """One measured (or planned) run, SI units, one row per sample.

    ``u`` is the motor command held from ``t[k]`` to ``t[k+1]``; ``commands``
    maps each switch to its 0/1 command; ``measured`` maps channel names
    (states, ``phi_<s>``, ``tau_s_<s>``) to samples.
    """

    path: str
    t: np.ndarray
    u: np.ndarray
    commands: dict[str, np.ndarray]
    measured: dict[str, np.ndarray]
    rate: float
    notes: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def channels_of(model: CasadiModel) -> dict[str, str]:
    """Measurable channels of a model and their SI units.

    >>> from testbed.compiler import compile_text
    >>> sorted(channels_of(compile_text("M-S-B-C-L")))
    ['phi_S', 'psi', 'psi_dot', 'q', 'q_dot', 'tau_s_S', 'theta']
    """
    out = {}
    for name in model.state_names:
        if name.startswith("h_"):
            continue  # Bouc-Wen states are not measurable
        out[name] = "rad/s" if name.endswith("_dot") else "rad"
    for s in model.springs:
        out[f"phi_{s.name}"] = "rad"
        out[f"tau_s_{s.name}"] = "N*m"
    return out


def control_unit(model: CasadiModel) -> str:
    return "rad/s" if model.motor_source == MotorSource.VELOCITY else "N*m"


def parse_columns(text: str | None) -> dict[str, str]:
    """``"q=link_angle,tau_s_S=torque [N*m]"`` -> {model name: file column}.

    >>> parse_columns("q=link_angle, tau_s_S=torque [N*m]")
    {'q': 'link_angle', 'tau_s_S': 'torque [N*m]'}
    """
    out: dict[str, str] = {}
    if not text:
        return out
    for item in str(text).split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise DataError(f"--columns: cannot read {item.strip()!r}; write MODEL_NAME=FILE_COLUMN, "
                            f"e.g. q=link_angle")
        key, value = (s.strip() for s in item.split("=", 1))
        if not key or not value:
            raise DataError(f"--columns: {item.strip()!r} needs a name on both sides of '='")
        if key in out:
            raise DataError(f"--columns: {key} is mapped twice ({key}={out[key]} and {key}={value}); "
                            f"map each name to one column")
        column = _split_header(value)[0]
        other = next((k for k, v in out.items() if _split_header(v)[0] == column), None)
        if other is not None:  # `cmd_B=brake,cmd_C=brake` had read one column for both switches, unsaid
            raise DataError(f"--columns: column {column!r} is mapped to both {other} and {key}; "
                            f"map each file column to one name")
        out[key] = value
    return out


def _split_header(cell: str) -> tuple[str, str | None]:
    m = _HEADER_RE.match(cell)
    if not m:
        return cell.strip(), None
    return m.group(1), (m.group(2).strip() if m.group(2) is not None else None)


def _read_table(path: Path) -> tuple[dict[str, tuple[str | None, list[str], list[int]]], list[str]]:
    """name -> (unit, raw cells, file line numbers); and the # comment lines."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read run log {str(path)!r}: {exc}") from None
    lines = text.splitlines()
    notes, body, numbers = [], [], []
    for i, line in enumerate(lines, start=1):
        if line.lstrip().startswith("#"):
            notes.append(line.lstrip()[1:].strip())
        elif line.strip():
            body.append(line)
            numbers.append(i)
    if not body:
        raise DataError(f"{path}: no header row and no data")
    rows = list(csv.reader(body))
    header = rows[0]
    if len(header) == 1:  # `no column 't' for time; columns: t [s];mode;cmd_B;...` had left the reader to guess
        for delim, what in ((";", "';'"), ("\t", "a tab")):
            if header[0].count(delim) >= 1:
                raise DataError(f"{path}:{numbers[0]}: the file seems to use {what} as its delimiter (header "
                                f"{body[0][:60]!r}{'...' if len(body[0]) > 60 else ''}); testbed reads comma-separated "
                                f"logs: export with ',' between fields"
                                + (" and '.' as the decimal mark" if delim == ";" else ""))
    table: dict[str, tuple[str | None, list[str], list[int]]] = {}
    for j, cell in enumerate(header):
        name, unit = _split_header(cell)
        if not name:
            continue
        if name in table:
            raise DataError(f"{path}:{numbers[0]}: column {name!r} appears twice in the header")
        cells = []
        for r, row in enumerate(rows[1:]):
            if len(row) != len(header):
                raise DataError(f"{path}:{numbers[r + 1]}: {len(row)} fields, the header has {len(header)}")
            cells.append(row[j])
        table[name] = (unit, cells, numbers[1:])
    if len(rows) < 3:
        raise DataError(f"{path}: needs at least two samples, found {len(rows) - 1}")
    return table, notes


def _read_mat(path: Path) -> tuple[dict[str, tuple[str | None, list, list[int]]], list[str]]:
    from scipy.io import loadmat

    try:
        data = loadmat(str(path), squeeze_me=True)
    except Exception as exc:  # scipy raises several classes for a bad file
        raise DataError(f"cannot read run log {str(path)!r} as a MATLAB .mat file: {exc}") from None
    table = {}
    for key, value in data.items():
        if key.startswith("__"):
            continue
        arr = np.atleast_1d(np.asarray(value))
        if arr.ndim == 1 and arr.dtype.kind in "fiub" and arr.size > 1:
            table[str(key)] = (None, list(arr.astype(float)), list(range(1, arr.size + 1)))
    if not table:
        raise DataError(f"{path}: no numeric vectors in the .mat file")
    return table, []


def _where(path: Path, line: int, mat: bool) -> str:
    return f"{path}: sample {line}" if mat else f"{path}:{line}"


def read_run(path: str | Path, model: CasadiModel, columns: dict[str, str] | str | None = None,
             rate: float | None = CONTROLLER_RATE, require_measured: bool = True) -> Run:
    """Read and check a run log for `model`.

    Parameters
    ----------
    path : CSV (``#`` comments, header with optional ``[unit]``) or ``.mat``.
    model : the model whose command and channel names the log is matched to.
    columns : {model name: file column} or the ``--columns`` text.
    rate : the commands' own rate [Hz]; a log sampled more than 5 % away from
        it is refused (nothing is resampled).  None: any rate.  ``Run.rate`` is
        the log's own (measured) rate.
    require_measured : refuse a log without any measured channel (a plan has none).

    Raises
    ------
    DataError
        Missing time or command column, time not strictly increasing, NaN or
        empty cells, command values other than 0/1, a unit of the wrong
        dimension, a sampling rate far from `rate` or very irregular sampling.

    Examples
    --------
    >>> import tempfile, os, testbed
    >>> m = testbed.compile_text("M-S-B-C-L")
    >>> f = os.path.join(tempfile.mkdtemp(), "run.csv")
    >>> _ = open(f, "w").write("# a comment\\nt [ms],u [rad/s],cmd_B,cmd_C,link [deg]\\n"
    ...                        "0,0,0,1,10\\n1,0.5,0,1,10.5\\n2,0.5,0,1,11\\n")
    >>> run = read_run(f, m, columns="q=link")
    >>> run.rate, round(float(run.measured["q"][2]), 4)
    (1000.0, 0.192)
    """
    path = Path(path)
    if model.options.get("arm"):  # one command column is read and replayed: an arm's run had been scrambled
        joints = ", ".join(j["name"] for j in model.options["arm"]["joints"])
        raise RequestError(f"{path}: compare and identify replay a single-joint testbed (one motor command); "
                           f"{model.name} is an arm (joints {joints}), whose runs they cannot replay yet")
    mapping = parse_columns(columns) if isinstance(columns, str) or columns is None else dict(columns)
    mat = path.suffix.lower() == ".mat"
    table, notes = _read_mat(path) if mat else _read_table(path)
    known = channels_of(model)
    control = model.control_names[0]
    wanted = {"t": "s", control: control_unit(model)}
    wanted.update({f"cmd_{s.name}": "" for s in model.switches})
    for key in mapping:
        if key not in wanted and key not in known:
            raise DataError(f"--columns: {key!r} is not a command or channel of the model"
                            f"{suggest(key, list(wanted) + list(known))}; known: {', '.join(list(wanted) + list(known))}")
    # a file column that --columns claims for another name is not read under its own name
    claimed = {_split_header(v)[0] for v in mapping.values()}

    def column(name: str, unit: str, required: bool) -> np.ndarray | None:
        source = mapping.get(name, name)
        fname, override = _split_header(source)
        if fname not in table or (name not in mapping and fname in claimed):
            if not required and (name not in mapping or fname in table):  # mapped by name: it must be there
                return None
            what = ("time" if name == "t" else "the motor command" if name == control
                    else f"switch {name[4:]}'s command" if name.startswith("cmd_") else name)
            if fname in table:  # there, but --columns gives it to another name
                other = next(k for k, v in mapping.items() if _split_header(v)[0] == fname)
                raise DataError(f"{path}: column {fname!r} is mapped to {other} by --columns, so {what} has no "
                                f"column; map one with --columns {name}=COLUMN")
            raise DataError(
                f"{path}: no column {fname!r} for {what}{suggest(fname, table)}; columns: {', '.join(table)}; "
                f"map one with --columns {name}=COLUMN"
            )
        file_unit, cells, lines = table[fname]
        unit_text = override if override is not None else file_unit
        values = np.empty(len(cells))
        for k, cell in enumerate(cells):
            try:
                values[k] = _number(cell)
            except (TypeError, ValueError):
                values[k] = math.nan if str(cell).strip() in ("", "nan", "NaN") else _bad(path, lines[k], mat, fname, cell)
            if not math.isfinite(values[k]):
                raise DataError(f"{_where(path, lines[k], mat)}: column {fname!r} is empty or not finite "
                                f"({str(cell).strip() or 'empty'}); drop or fill the sample, testbed does not interpolate")
        if unit_text and unit:
            values = values * _factor(unit_text, unit, f"{path}: column {fname!r}")
        elif unit_text and not unit and unit_text not in ("-", "1", "0/1"):
            _factor(unit_text, "dimensionless", f"{path}: column {fname!r}")
        return values

    t = column("t", "s", True)
    tname = _split_header(mapping.get("t", "t"))[0]
    lines_t = table[tname][2]
    if mat:  # a CSV row holds every column; a .mat file's vectors may differ in length
        used = [control] + [f"cmd_{s.name}" for s in model.switches] + list(known)
        sources = [_split_header(mapping.get(n, n))[0] if n in mapping or n not in claimed else None for n in used]
        odd = [f"{f!r} has {len(table[f][1])}" for f in dict.fromkeys(sources)
               if f in table and len(table[f][1]) != len(t)]
        if odd:
            raise DataError(f"{path}: the vectors differ in length: {tname!r} has {len(t)} samples, "
                            f"{', '.join(odd)}; every variable needs one value per time stamp")
    dt = np.diff(t)
    bad = np.where(dt <= 0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        raise DataError(f"{_where(path, lines_t[k], mat)}: time is not increasing (t = {t[k]:.6g} s after "
                        f"{t[k - 1]:.6g} s); the log must be sorted with no repeated samples")
    median = float(np.median(dt))
    fs = 1.0 / median
    if rate is not None and abs(fs / rate - 1) > RATE_TOLERANCE:
        raise DataError(f"{path}: sampled at {fs:.6g} Hz, but the commands were sent at {rate:g} Hz; "
                        f"testbed does not resample a log silently: export it at {rate:g} Hz or pass "
                        f"--rate {fs:.6g} if the commands were really sent at that rate")
    jitter = np.where(np.abs(dt - median) > 0.5 * median)[0]
    if len(jitter):
        k = int(jitter[0]) + 1
        raise DataError(f"{_where(path, lines_t[k], mat)}: irregular sampling: a step of {dt[k - 1] * 1e3:.4g} ms "
                        f"where the log's steps are {median * 1e3:.4g} ms (samples missing?)")
    u = column(control, control_unit(model), True)
    commands = {}
    for sw in model.switches:
        c = column(f"cmd_{sw.name}", "", True)
        if not np.all((c == 0) | (c == 1)):
            k = int(np.where((c != 0) & (c != 1))[0][0])
            fname = _split_header(mapping.get(f"cmd_{sw.name}", f"cmd_{sw.name}"))[0]
            raise DataError(f"{_where(path, table[fname][2][k], mat)}: switch command {fname!r} must be 0 "
                            f"(released) or 1 (engaged), got {c[k]:g}")
        commands[sw.name] = c.astype(int)
    measured = {}
    for name, unit in known.items():
        values = column(name, unit, False)
        if values is not None:
            measured[name] = values
    if require_measured and not measured:
        raise DataError(f"{path}: no measured channel; a run log needs at least one of {', '.join(known)} "
                        f"(columns: {', '.join(table)}; map one with --columns q=COLUMN)")
    # the log's own rate (`compare --rate 1010` on a 1 kHz log had said "at 1010 Hz"); `rate` where
    # the two agree but for the round-off of the time stamps (float32 ones too)
    measured_rate = float(rate) if rate is not None and abs(fs / rate - 1) < 1e-4 else fs
    return Run(str(path), t, u, commands, measured, measured_rate, notes)


#: a number as a log writes one; Python's float() also takes `1_000` and non-ASCII digits
_NUMBER = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|[+-]?(inf|infinity|nan)", re.IGNORECASE)


def _number(cell) -> float:
    """A cell's value; a text cell must read as a decimal number (ValueError otherwise)."""
    if isinstance(cell, str) and not _NUMBER.fullmatch(cell.strip()):
        raise ValueError(f"not a number: {cell!r}")
    return float(cell)


def _bad(path: Path, line: int, mat: bool, name: str, cell) -> float:
    raise DataError(f"{_where(path, line, mat)}: column {name!r} holds {str(cell)!r}, not a number")


def _factor(unit: str, target: str, what: str) -> float:
    from testbed.compiler.units import registry  # pint: only when a log's units are read

    ureg = registry()
    try:
        q = ureg.Quantity(1.0, unit)
    except Exception as exc:  # pint raises several classes for unknown units
        raise DataError(f"{what}: cannot read unit {unit!r}: {exc}") from None
    try:
        return float(q.to(target or "dimensionless").magnitude)
    except Exception:
        raise DataError(f"{what}: unit [{unit}] has dimension {q.dimensionality}, the model's channel is in "
                        f"[{target}]") from None


#: the file types a run is written as (`write_run`) and read back from (`read_run`)
RUN_SUFFIXES = (".csv", ".mat")


def check_run_output(path: str | Path, flag: str = "-o") -> Path:
    """`path` if a run can be written there as a file `read_run` reads back: a name ending in
    .csv or .mat (or an existing device or pipe, written as CSV).  ``-o x.mat`` had written
    CSV text under a .mat name, which testbed could not read; ``-o x.txt`` is refused too.

    >>> check_run_output("plan.csv").name, check_run_output("plan.MAT").name
    ('plan.csv', 'plan.MAT')
    >>> check_run_output("plan.txt")
    Traceback (most recent call last):
    testbed.errors.RequestError: -o plan.txt: a run is written as CSV (.csv) or MATLAB (.mat); give a name ending in .csv or .mat
    """
    path = Path(path)
    if path.suffix.lower() in RUN_SUFFIXES or (path.exists() and not path.is_file() and not path.is_dir()):
        return path
    raise RequestError(f"{flag} {path}: a run is written as CSV (.csv) or MATLAB (.mat); "
                       f"give a name ending in .csv or .mat")


def write_run(run: Run, model: CasadiModel, path: str | Path, comments: list[str] | None = None) -> Path:
    """Write a run (commands and measured channels) as CSV with ``[unit]`` headers
    and ``#`` comment lines, readable by `read_run` and by ``pandas.read_csv(comment="#")``;
    as a MATLAB file (one column vector per name, SI units, the comments and units as
    ``header`` and ``units``) if `path` ends in .mat.  Lines end in LF.

    Examples
    --------
    >>> import os, tempfile, numpy as np, testbed
    >>> m = testbed.compile_text("M-S-B-C-L")
    >>> t = np.arange(3) / 1000.0
    >>> run = Run("x", t, 0 * t, {"B": np.zeros(3, int), "C": np.ones(3, int)}, {"q": t}, 1000.0)
    >>> f = write_run(run, m, os.path.join(tempfile.mkdtemp(), "r.csv"), comments=["made by hand"])
    >>> f.read_text().splitlines()[:2]
    ['# made by hand', 't [s],u [rad/s],cmd_B,cmd_C,q [rad]']
    >>> float(read_run(write_run(run, m, f.with_suffix(".mat")), m).measured["q"][2])
    0.002
    """
    path = check_run_output(path, "write_run:")
    units = channels_of(model)
    control = model.control_names[0]
    if path.suffix.lower() == ".mat":
        from scipy.io import savemat

        data = {"t": np.asarray(run.t, dtype=float), control: np.asarray(run.u, dtype=float)}
        data.update({f"cmd_{s}": np.asarray(c, dtype=float) for s, c in run.commands.items()})
        data.update({k: np.asarray(v, dtype=float) for k, v in run.measured.items()})
        data["units"] = {"t": "s", control: control_unit(model), **{k: units[k] for k in run.measured}}
        data["header"] = np.array(list(comments or []) or [""], dtype=object)
        savemat(str(path), data, oned_as="column")
        return path
    names = ["t [s]", f"{control} [{control_unit(model)}]"] + [f"cmd_{s}" for s in run.commands]
    names += [f"{k} [{units[k]}]" for k in run.measured]
    cols = [run.t, run.u] + list(run.commands.values()) + list(run.measured.values())
    ints = {2 + i for i in range(len(run.commands))}
    with path.open("w", newline="") as fh:
        for line in comments or []:
            fh.write(f"# {line}\n")
        w = csv.writer(fh, lineterminator="\n")  # as the comment lines (the csv default is CRLF)
        w.writerow(names)
        for k in range(run.n):
            w.writerow([int(c[k]) if j in ints else repr(float(c[k])) for j, c in enumerate(cols)])
    return path
