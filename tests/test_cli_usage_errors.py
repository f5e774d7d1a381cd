"""Usage errors (unknown option, missing value, bad choice, missing argument, unknown command) in the
project's format, for the top-level parser and every sub-command: ``skelanim: error: <problem>`` and
one hint line naming ``skelanim <command> --help``; exit 2, no argparse usage block, no traceback."""
import argparse
import re
import subprocess
import sys

import pytest

from skelanim.cli import build_parser, main


def _commands():
    for act in build_parser()._actions:
        if isinstance(act, argparse._SubParsersAction):
            return act.choices
    raise AssertionError("no sub-commands")


COMMANDS = _commands()


def _said(capsys, argv, prog):
    assert main(argv) == 2, argv
    cap = capsys.readouterr()
    assert cap.out == ""
    lines = cap.err.splitlines()
    assert len(lines) == 2, cap.err
    assert lines[0].startswith("skelanim: error: ") and len(lines[0]) > len("skelanim: error: ") + 5, cap.err
    assert lines[1] == f"skelanim: try '{prog} --help' for the options", cap.err
    assert "usage:" not in cap.err and "Traceback" not in cap.err
    return lines[0]


def _full_argv(name, sp):
    """``name`` with a value for every required option and positional, so that only the mistake we add
    is wrong."""
    argv = [name]
    for act in sp._actions:
        if act.required and act.option_strings:         # (chunk --type: 4 characters)
            argv += [act.option_strings[0], "USER" if act.dest == "type" else "x.spu"]
        elif not act.option_strings and act.nargs in (None, "+"):
            argv.append("x.spu")
    return argv


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_says_usage_errors_in_the_project_format(name, capsys):
    sp = COMMANDS[name]
    prog = f"skelanim {name}"
    base = _full_argv(name, sp)
    line = _said(capsys, [*base, "--no-such-option"], prog)
    assert line == "skelanim: error: unrecognized argument: --no-such-option"
    valued = [a for a in sp._actions if a.option_strings and a.nargs is None and a.type is not None
              or a.option_strings and a.choices]
    if valued:                                          # an option given without its value
        opt = valued[0].option_strings[-1]
        assert _said(capsys, [*base, opt], prog) == f"skelanim: error: argument {'/'.join(valued[0].option_strings)}: expected one argument"
    for act in sp._actions:                             # a value outside the choices
        if act.option_strings and act.choices:
            line = _said(capsys, [*base, act.option_strings[-1], "nonsense"], prog)
            assert "invalid choice: 'nonsense'" in line, line
            break
    required = [a for a in sp._actions if a.required]
    if required:                                        # nothing but the command
        line = _said(capsys, [name], prog)
        assert "the following arguments are required" in line, line


def test_top_level_usage_errors(capsys):
    line = _said(capsys, ["bak"], "skelanim")
    assert line.startswith("skelanim: error: unknown command 'bak'; did you mean 'bake'?"), line
    assert "bench" in line                              # the commands are listed
    assert _said(capsys, [], "skelanim").startswith("skelanim: error: no command given (commands: info, ")
    assert _said(capsys, ["--allow-dir"], "skelanim") == "skelanim: error: argument --allow-dir: expected one argument"
    # a folder that is not there (or a file) is said, not silently allowed
    assert _said(capsys, ["--allow-dir", "/no/such/dir", "info"], "skelanim") == \
        "skelanim: error: argument --allow-dir: /no/such/dir: no such folder"
    assert _said(capsys, ["--allow-dir", __file__, "info"], "skelanim") == \
        f"skelanim: error: argument --allow-dir: {__file__}: not a folder"
    # an option the command does not take: the hint names that command's --help
    assert _said(capsys, ["info", "x.glb", "--frobnicate"], "skelanim info") == \
        "skelanim: error: unrecognized argument: --frobnicate"
    assert _said(capsys, ["render", "--bones", "some", "-o", "x.png"], "skelanim render").startswith(
        "skelanim: error: argument --bones: expected nothing or 'all'")


def test_usage_error_of_the_installed_command_line():
    r = subprocess.run([sys.executable, "-m", "skelanim.cli", "bake", "--loop", "sideways", "-o", "x.npz"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stdout == ""
    assert re.fullmatch(r"skelanim: error: argument --loop: invalid choice: 'sideways' \(choose from .*\)\n"
                        r"skelanim: try 'skelanim bake --help' for the options\n", r.stderr), r.stderr
