"""`teasim --help` lists every command without importing its dependencies; a command's flags are parsed in full."""

from __future__ import annotations

import subprocess
import sys

from harvest.cli import build_parser, command_summaries, main


def _choices(parser):
    sub = next(a for a in parser._actions if a.dest == "command")
    return {name: p.description for name, p in sub.choices.items()}, \
        {a.dest: a.help for a in sub._choices_actions}


def test_help_imports_neither_torch_nor_mujoco():
    code = ("import sys; from harvest.cli import main; rc = main(['--help']); "
            "print(rc, 'torch' in sys.modules, 'mujoco' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "episode" in out and "train" in out
    assert out.strip().splitlines()[-1] == "0 False False"


def test_the_listing_is_the_registered_commands_with_their_help():
    _, full_help = _choices(build_parser())  # every module imported and registered
    _, listed_help = _choices(build_parser(""))  # every command listed only
    assert listed_help == full_help and set(full_help) == set(command_summaries())
    assert all(full_help.values()), "a command without a one-line help"


def test_only_the_named_command_is_registered_in_full(capsys):
    descriptions, _ = _choices(build_parser("val"))
    assert descriptions["val"] and descriptions["episode"] is None
    assert main(["val", "--batch", "0", "--weights", "x.pt"]) == 2  # val's own flag checks ran
    assert "--batch" in capsys.readouterr().err
