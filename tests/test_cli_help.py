"""The three command lines: plain-text help for every command, help for every option, --version."""
import argparse
import subprocess
import sys

import pytest

from telemicro_contract import __version__
from telemicro_design.cli import build_parser as design_parser
from telemicro_id.cli import build_parser as id_parser
from telemicro_runtime.cli import build_parser as runtime_parser

PARSERS = {"telemicro-id": id_parser, "telemicro-design": design_parser, "telemicro-runtime": runtime_parser}


def _walk(parser, path=()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, path + (name,))


@pytest.mark.parametrize("prog", list(PARSERS))
def test_every_option_has_help_and_the_help_is_plain_text(prog):
    commands = list(_walk(PARSERS[prog]()))
    assert len(commands) >= 3
    for path, parser in commands:
        text = parser.format_help()
        for markup in ("``", ":func:", ":mod:", ":class:", "::\n", "(later)"):
            assert markup not in text, (prog, path, markup)
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
                continue
            assert action.help and action.help.strip(), (prog, path, action.dest)


@pytest.mark.parametrize("prog", list(PARSERS))
def test_version(prog):
    module = {"telemicro-id": "telemicro_id.cli", "telemicro-design": "telemicro_design.cli",
              "telemicro-runtime": "telemicro_runtime.cli"}[prog]
    p = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == f"{prog} {__version__}", (p.stdout, p.stderr)
    assert __version__ == "0.1.0"  # pyproject.toml's version, read from the installed distribution
