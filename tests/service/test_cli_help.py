"""``graspdb --help`` and every command's help: a metavar and a help text for every parameter;
a usage error (unknown option, wrong type, missing argument) is one line and exit status 2."""

from __future__ import annotations

import subprocess
import sys

import pytest
import typer.main
from typer.testing import CliRunner

from service.cli import app
from tests.service.conftest import REPO

runner = CliRunner()
GENERIC = {"<str>", "<path>", "<int>", "<float>", "<text>", "TEXT", "PATH", "INTEGER", "FLOAT",
           "<int range>", "<float range>", "<boolean>", "BOOLEAN"}


def _commands(group, path=()):
    for name, sub in group.commands.items():
        if hasattr(sub, "commands"):
            yield from _commands(sub, (*path, name))
        else:
            yield (*path, name), sub


COMMANDS = list(_commands(typer.main.get_command(app)))


def test_every_command_is_listed() -> None:
    names = {" ".join(p) for p, _ in COMMANDS}
    assert {"adapt", "correspond", "descriptor", "retrieve", "quality", "simulate", "serve",
            "seed", "worker", "db upgrade", "demo add", "demo list"} <= names


@pytest.mark.parametrize("path, command", COMMANDS, ids=[" ".join(p) for p, _ in COMMANDS])
def test_every_parameter_has_a_metavar_and_help(path, command) -> None:
    assert command.help, path
    for param in command.params:
        assert getattr(param, "help", None), f"{' '.join(path)} {param.name}: no help"
        if getattr(param, "is_flag", False):
            continue
        assert param.metavar and param.metavar not in GENERIC, \
            f"{' '.join(path)} {param.name}: metavar {param.metavar!r}"
        # the option keeps its lower-case name (typer renames an option after an equal metavar)
        for opt in getattr(param, "opts", []):
            assert opt == opt.lower(), (path, opt)
    r = runner.invoke(app, [*path, "--help"], terminal_width=100)
    assert r.exit_code == 0, r.output
    usage = next(line for line in r.output.splitlines() if "Usage:" in line)
    assert f"Usage: graspdb {' '.join(path)}" in usage
    assert "{" not in usage, usage  # required arguments named plainly (MESH, not {MESH})


def test_usage_names_required_arguments_plainly() -> None:
    r = runner.invoke(app, ["demo", "add", "--help"], terminal_width=100)
    assert "Usage: graspdb demo add [OPTIONS] MESH GRASPS.json" in r.output


def test_root_help_and_version() -> None:
    r = runner.invoke(app, ["--help"], terminal_width=100)
    assert r.exit_code == 0 and "Usage: graspdb [OPTIONS] COMMAND" in r.output
    for name in ("adapt", "retrieve", "correspond", "descriptor", "demo", "serve"):
        assert f" {name} " in r.output
    v = runner.invoke(app, ["--version"])
    assert v.exit_code == 0 and v.output.startswith("graspdb ")


@pytest.mark.parametrize("args, message", [
    (["adapt", "x.ply", "-k", "abc"], "'abc' is not a valid int"),
    (["adapt", "--bogus"], "No such option: --bogus"),
    (["nope"], "No such command 'nope'"),
    (["demo", "list", "--limit", "0"], "--limit"),
    (["quality"], "Missing argument 'MESH'"),
    (["simulate", "m.ply", "--gripper", "x", "--grasp", "g.json", "--trials", "0"], "--trials"),
])
def test_usage_errors_are_one_line_and_exit_2(args, message) -> None:
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("graspdb: error: "), r.output
    assert message in lines[0] and "--help" in lines[0]


def test_the_console_script_names_itself_graspdb_and_starts_light() -> None:
    """``python -m service.cli`` (the entry point) prints ``graspdb`` usage, and ``--help``
    imports none of numpy, trimesh, SQLAlchemy (the commands import them when they run)."""
    code = ("import sys; from service.cli._app import main; sys.argv = ['graspdb', '--help']\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "print('HEAVY', sorted(m for m in "
            "('numpy', 'trimesh', 'scipy', 'sqlalchemy', 'fastapi') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       timeout=120, env={"PYTHONPATH": str(REPO), "COLUMNS": "100",
                                         "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    assert "Usage: graspdb [OPTIONS] COMMAND" in r.stdout
    assert "HEAVY []" in r.stdout, r.stdout
    bad = subprocess.run([sys.executable, "-m", "service.cli", "adapt", "--k", "x", "m.ply"],
                         cwd=REPO, capture_output=True, text=True, timeout=120,
                         env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.strip().splitlines() == [
        "graspdb: error: Invalid value for '-k' / '--k': 'x' is not a valid int. "
        "(see graspdb adapt --help)"]
