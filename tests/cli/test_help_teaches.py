"""Help that teaches: flags shown as flags, --set KEY=VALUE, -h and --version, groups listing their
commands, a unit split from its number answered with how to write it, a float parameter its unit."""

from __future__ import annotations

import pytest
import typer
from typer.testing import CliRunner

from labflow import __version__
from labflow.cli import app

WIDE = {"COLUMNS": "250"}


def invoke(*args: str):
    return CliRunner().invoke(app, list(args), env=WIDE, prog_name="labflow")


def command_paths(group, prefix=()):
    for name, command in group.commands.items():
        yield (*prefix, name)
        if hasattr(command, "commands"):
            yield from command_paths(command, (*prefix, name))


def test_version_and_short_help():
    out = invoke("--version")
    assert out.exit_code == 0 and out.stdout.strip() == f"labflow {__version__}"
    assert invoke("-h").stdout == invoke("--help").stdout
    assert invoke("show", "-h").stdout == invoke("show", "--help").stdout and "Usage: labflow show" in \
        invoke("show", "-h").stdout


def test_dash_h_is_the_help():
    out = invoke("-h")
    assert out.exit_code == 0 and out.stderr == "" and out.stdout == invoke("--help").stdout, out.output


@pytest.mark.parametrize("path", [(), ("show",), ("run",), ("handoff", "export"), ("afm", "level"),
                                  ("design", "imaging"), ("verify",)])
def test_help_shows_a_flag_as_a_flag_and_a_repeatable_option_by_name(path):
    out = invoke(*path, "--help")
    assert out.exit_code == 0, out.output
    options = [line for line in out.stdout.splitlines() if "--" in line]
    assert options and not [line for line in options if "<bool>" in line or "list[" in line]
    if path == ("run",):
        assert any("--set" in line and "KEY=VALUE" in line for line in options)


def test_every_command_has_its_flags_and_repeatable_options_named():
    from labflow.cli.common import _teach

    root = typer.main.get_command(app)  # as the app prepares its tree when it parses its arguments
    _teach(root, typer.Context(root, info_name="labflow", help_option_names=["-h", "--help"]))
    paths = list(command_paths(root))
    assert len(paths) > 30
    command = None
    for path in paths:
        command = root
        for name in path:
            command = command.commands[name]
        for param in command.params:
            if getattr(param, "is_flag", False) or getattr(param, "multiple", False):
                assert param.metavar is not None, (path, param.name)


def test_each_group_in_the_overview_lists_all_its_commands():
    root = typer.main.get_command(app)
    overview = invoke("--help").stdout
    groups = {name: cmd for name, cmd in root.commands.items() if hasattr(cmd, "commands")}
    assert {"afm", "design", "layout"} <= set(groups)
    for name, group in groups.items():
        line = next(row for row in overview.splitlines() if row.strip("│ ").startswith(f"{name} "))
        assert f"(commands: {', '.join(group.commands)})" in line, line


@pytest.mark.parametrize(("args", "advice"), [
    (["layout", "step-wedge", "--pitch", "1", "um"], "write 1um"),
    (["afm", "register", "afm_scan:x", "--layout", "layout:y", "--upsample", "2", "nm"], "write 2nm"),
])
def test_a_unit_split_from_its_number_says_how_to_write_it(args, advice):
    out = invoke(*args)
    assert out.exit_code == 2 and out.stderr.count("\n") == 1 and advice in out.stderr, out.output


def test_a_length_given_to_a_metres_parameter_says_its_unit(tmp_path):
    from labflow.store import Store

    Store.create(tmp_path / "labstore")
    lens = ["run", "recipes/fresnel_lens.toml", "--store", str(tmp_path / "labstore"), "--set"]
    out = invoke(*lens, "focal_length_m=10mm")
    assert out.exit_code == 2 and "it is in metres: write focal_length_m=0.01" in out.stderr, out.output
    out = invoke(*lens, "focal_length_m=ten")
    assert out.exit_code == 2 and "in metres, e.g. focal_length_m=0.01" in out.stderr, out.output


def test_a_legal_but_unusual_layout_warns_with_its_physical_size(tmp_path):
    from labflow.store import Store

    store = Store.create(tmp_path / "labstore")
    wedge = ["layout", "step-wedge", "--store", str(store.root), "--set", "patch_px=4", "--set", "gap_px=2"]
    usual = invoke(*wedge, "--pitch", "1um")
    assert usual.exit_code == 0 and "warning" not in usual.stderr, usual.output
    unusual = invoke(*wedge, "--pitch", "1mm", "--name", "wedge-mm")
    assert unusual.exit_code == 0, unusual.output
    assert "labflow: warning: layout wedge-mm is 4.8 cm x 4.8 cm (48 x 48 px at a 1000 µm pitch)" in \
        unusual.stderr, unusual.stderr
    assert store.get("layout:wedge-mm").metadata["pitch_m"] == [1e-3, 1e-3]
