"""The public API and the CLI surface."""

import subprocess
import sys

import pytest

import paramcad
from paramcad.cli import build_parser, main


def test_public_names_resolve():
    for name in paramcad.__all__:
        assert getattr(paramcad, name) is not None, name


def test_import_is_light():
    code = "import sys, paramcad; print('torch' in sys.modules, 'OCP' in sys.modules, 'build123d' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False", "False"]


def _subcommands(parser):
    for action in parser._subparsers._group_actions if parser._subparsers else []:
        for name, sub in action.choices.items():
            yield [name], sub
            if sub._subparsers:
                for rest, subsub in _subcommands(sub):
                    yield [name, *rest], subsub


def test_every_command_has_help(capsys):
    commands = list(_subcommands(build_parser()))
    assert {c[0] for c, _ in commands} >= {"families", "labels", "part", "demo", "measure", "dataset"}
    for words, _ in commands:
        with pytest.raises(SystemExit) as exc:
            main([*words, "--help"])
        assert exc.value.code == 0
        assert "usage:" in capsys.readouterr().out


def test_cli_errors_are_clean(capsys, tmp_path):
    bad = tmp_path / "bad.step"
    bad.write_text("garbage")
    assert main(["measure", str(bad)]) == 2
    assert "not a STEP file" in capsys.readouterr().err
