"""The README's commands and the CLI's `--help` say the same thing (fast: argparse, one compile)."""

from __future__ import annotations

import argparse
import re
import shlex

import pytest

from testbed.cli import main
from testbed.cli.main import build_parser

from conftest import ROOT

README = (ROOT / "README.md").read_text(encoding="utf-8")


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _options(sp: argparse.ArgumentParser) -> set[str]:
    out = set()
    for action in sp._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        out.update(o for o in action.option_strings if o != "--out")  # the documented alias of -o/--output
    return out


def _reference_rows() -> dict[str, str]:
    section = README.split("## Command reference", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\|\s*`(\w+)[^`]*`\s*\|(.*)\|\s*$", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def test_command_reference_lists_every_option_and_only_those():
    rows, subs = _reference_rows(), _subparsers()
    assert set(rows) == set(subs)
    for name, sp in subs.items():
        documented = set(re.findall(r"(?<![\w-])(-o|--[a-z][a-z0-9-]*)", rows[name].replace("-o/--output", "-o --output")))
        assert documented == _options(sp), (name, documented ^ _options(sp))


def test_help_states_the_defaults_it_has():
    for name, sp in _subparsers().items():
        for action in sp._actions:
            if action.default in (None, False, [], argparse.SUPPRESS) or not action.option_strings:
                continue
            shown = {str(action.default)} | ({f"{action.default:g}"} if isinstance(action.default, float) else set())
            assert any(x in (action.help or "") for x in shown), (name, action.option_strings, action.default)


def _readme_commands() -> list[str]:
    blocks = re.findall(r"```(?:bash|console)\n(.*?)```", README, re.S)
    lines = [ln for b in blocks for ln in b.replace("\\\n", " ").splitlines()]  # join continued lines
    inline = re.findall(r"`(testbed [^`]+)`", README)
    cmds = []
    for ln in lines + inline:
        ln = ln.strip()
        ln = ln[2:] if ln.startswith("$ ") else ln
        # skip prose mentions (`testbed solve`) and elided ones (`testbed search ... --method relaxed`)
        if ln.startswith("testbed ") and "COMMAND" not in ln and "..." not in ln and len(ln.split()) > 2:
            cmds.append(ln.split(" #", 1)[0].strip())
    return cmds


def test_every_readme_command_parses():
    parser = build_parser()
    cmds = _readme_commands()
    assert len(cmds) >= 10
    for cmd in cmds:
        argv = shlex.split(cmd)[1:]
        try:
            parser.parse_args(argv)
        except SystemExit:
            pytest.fail(f"README command does not parse: {cmd}")


def test_tour_compile_prints_what_the_readme_shows(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    block = README.split("$ testbed compile configs/bsa.tb\n", 1)[1].split("```", 1)[0]
    assert main(["compile", "configs/bsa.tb"]) == 0
    out = [line.rstrip() for line in capsys.readouterr().out.splitlines()]
    shown = [line.rstrip() for line in block.splitlines() if line.strip() and line.strip() != "..."]
    for line in shown:
        assert line in out, line


@pytest.mark.slow
@pytest.mark.ci
def test_tour_solve_prints_what_the_readme_shows(capsys, monkeypatch, tmp_path):
    """The main job of the README: numbers as printed (to their last digit but one)."""
    monkeypatch.chdir(ROOT)
    cmd = next(c for c in _readme_commands() if c.startswith("testbed solve configs/bsa.tb --sequence BRK,SEA") and "--csv" in c)
    argv = shlex.split(cmd)[1:]
    for flag in ("--csv", "--plot"):
        if flag in argv:
            i = argv.index(flag)
            argv[i + 1] = str(tmp_path / argv[i + 1])
    assert main(argv) == 0
    out = capsys.readouterr().out
    block = README.split(cmd, 1)[1].split("```", 1)[0]

    def number(text, label):
        return float(re.search(label + r"\s+([-+]?[\d.]+)", text).group(1))

    assert number(out, "final link velocity") == pytest.approx(number(block, "final link velocity"), abs=2e-3)
    assert number(out, r"phase durations\s+BRK") == pytest.approx(number(block, r"phase durations\s+BRK"), abs=2e-3)
