"""The report writers refuse what they cannot write with testbed's own errors, as a newcomer met
them: a folder or a file on the way given for a figure or table, a file type matplotlib does not
write, the model and the solution swapped; and the .mat file's header says how to read a .mat."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from conftest import CONFIGS
from testbed.errors import OutputError, RequestError


@pytest.fixture(scope="module")
def launch():
    from testbed import compile_file
    from testbed.optimal.launch import make_spec, solve_launch

    model = compile_file(CONFIGS / "bsa.tb", params="calibrated")
    sol = solve_launch(model, make_spec(("BRK", "SEA"), tf=0.3, model=model), refine=False, n_starts=2)
    return model, sol


def _throw_result():
    """A `ThrowResult` with nothing in it: the writers refuse the path before they read it."""
    from testbed.optimal.throw import ThrowResult

    return ThrowResult.__new__(ThrowResult)


def _figure_writers(model, sol):
    """Every figure writer of `testbed.report`, as ``(name, write(path))``."""
    from testbed.report.arm_plots import plot_strobe, plot_throw_sweep, write_gif
    from testbed.report.plots import plot_energy, plot_solution, plot_sweep

    return [("plot_solution", lambda p: plot_solution(model, sol, p)),
            ("plot_sweep", lambda p: plot_sweep([], p, "x")),
            ("plot_energy", lambda p: plot_energy(model, [("t_f=0.3", sol)], p)),
            ("plot_strobe", lambda p: plot_strobe(model, _throw_result(), p)),
            ("write_gif", lambda p: write_gif(model, _throw_result(), p)),
            ("plot_throw_sweep", lambda p: plot_throw_sweep([], [], p))]


def test_a_figure_writer_refuses_a_folder(launch, tmp_path):
    """plot_solution(m, sol, "dd") for a folder dd had written dd.png and returned dd, where
    write_csv and write_mat refuse a folder."""
    model, sol = launch
    folder = tmp_path / "dd"
    folder.mkdir()
    for name, write in _figure_writers(model, sol):
        with pytest.raises(OutputError, match=r"'.*dd' is a folder; give a file name"):
            write(folder)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dd"] and not any(folder.iterdir())


def test_a_figure_writer_refuses_a_type_matplotlib_does_not_write(launch, tmp_path):
    """plot_solution(m, sol, "f.txt") had been matplotlib's ValueError; a name without a suffix
    had been written as `name.png`; a GIF named .png had been written as a (PNG) file."""
    model, sol = launch
    for name, write in _figure_writers(model, sol):
        gif = name == "write_gif"
        for bad in ("f.txt", "figure") + (("f.png",) if gif else ()):
            with pytest.raises(OutputError, match=rf"'.*{bad}' is not a file type an? (figure|animation) is written "
                                                  rf"as; give a name ending in \.{'gif' if gif else 'png, .pdf'}"):
                write(tmp_path / bad)
    assert not list(tmp_path.iterdir())
    from testbed.report.plots import figure_output, plot_solution

    assert figure_output(tmp_path / "f.PDF") == tmp_path / "f.PDF"  # matplotlib reads the suffix in any case
    assert plot_solution(model, sol, tmp_path / "new" / "f.svg").is_file()  # its folder made, as write_csv does


def test_a_file_on_the_way_is_refused(launch, tmp_path):
    """write_csv(m, sol, "notes.txt/x.csv") had been a raw FileExistsError (and a figure a
    FileNotFoundError)."""
    from testbed.report.plots import plot_solution
    from testbed.report.writers import write_csv, write_json, write_mat

    model, sol = launch
    notes = tmp_path / "notes.txt"
    notes.write_text("mine\n")
    for write, name in ((lambda p: write_csv(model, sol, p), "x.csv"), (lambda p: write_mat(model, sol, p), "x.mat"),
                        (lambda p: write_json(sol, p), "x.json"), (lambda p: plot_solution(model, sol, p), "x.png")):
        for path in (notes / name, notes / "deeper" / name):
            with pytest.raises(OutputError, match=rf"cannot write '.*{name}': '.*notes.txt' is a file, not a folder"):
                write(path)
    assert notes.read_text() == "mine\n" and sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_swapped_arguments_say_the_order(launch, tmp_path):
    """write_csv(sol, model, path) had been an AttributeError from inside the table."""
    from testbed.report.plots import plot_solution
    from testbed.report.writers import trajectory_table, write_csv, write_json, write_mat

    model, sol = launch
    for name, write in (("write_csv", write_csv), ("write_mat", write_mat), ("plot_solution", plot_solution)):
        with pytest.raises(RequestError, match=rf"^{name}\(model, sol, path\): the arguments are in the wrong order "
                                               rf"\(model is a Solution, sol is a CasadiModel\); give them in the "
                                               rf"order {name}\(model, sol, path\)$"):
            write(sol, model, tmp_path / "x.png")
    with pytest.raises(RequestError, match=r"trajectory_table\(model, sol\): the arguments are in the wrong order"):
        trajectory_table(sol, model)
    with pytest.raises(RequestError, match=r"^write_json\(sol, path\): sol must be a Solution, got a CasadiModel$"):
        write_json(model, tmp_path / "x.json")
    with pytest.raises(RequestError, match=r"^write_csv\(model, sol, path\): sol must be a Solution, got a PosixPath$"):
        write_csv(model, tmp_path / "x.csv", sol)
    with pytest.raises(RequestError, match=r"^path: give a file name \(a str or Path\), got a Solution$"):
        write_json(sol, sol)
    assert not list(tmp_path.iterdir())


def _csv_modes(path):
    text = path.read_text()
    rows = list(csv.reader(io.StringIO("\n".join(l for l in text.splitlines() if not l.startswith("#")))))
    return [r[rows[0].index("mode")] for r in rows[1:]]


def test_the_mat_header_says_how_to_read_the_mat(launch, tmp_path):
    """The .mat's header had been the CSV's: read with pandas, units in [brackets], lambda empty
    where not engaged; the .mat holds NaN there, a `units` struct, and `mode` as a number."""
    from scipy.io import loadmat

    from testbed.report.writers import csv_header, write_csv, write_mat

    model, sol = launch
    mat = loadmat(str(write_mat(model, sol, tmp_path / "l.mat")))
    header = [str(line[0]) for line in mat["header"].ravel()]
    text = "\n".join(header)
    assert "pandas" not in text and "[brackets]" not in text and "empty where" not in text
    assert "scipy.io.loadmat(path)" in text and "struct units" in text
    assert "lambda_<switch>: constraint torque of that switch, NaN where it is not engaged" in text
    assert "1-based index into mode_names" in text
    assert header[:3] == csv_header(model, sol)[:3]  # what was solved: as in the CSV
    # the header's claims hold: mode_names.ravel()[int(mode[k]) - 1][0] is the CSV's mode; NaN where not engaged
    names = mat["mode_names"].ravel()
    modes = [str(names[int(k) - 1][0]) for k in mat["mode"].ravel()]
    assert modes == _csv_modes(write_csv(model, sol, tmp_path / "l.csv"))
    lam_b = mat["lambda_B"].ravel()
    assert np.isnan(lam_b[np.array(modes) == "SEA"]).all() and np.isfinite(lam_b[np.array(modes) == "BRK"]).all()
    assert str(mat["units"][0, 0]["lambda_B"][0]) == "N*m" and "mode" not in mat["units"].dtype.names
    # the CSV keeps its own
    csv_text = (tmp_path / "l.csv").read_text()
    assert "# read with pandas.read_csv(path, comment='#'); units in [brackets]" in csv_text
    assert "loadmat" not in csv_text
