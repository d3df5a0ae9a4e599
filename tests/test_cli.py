"""The `slotvla` command's registry: `--help` lists every command without importing one, and a
command imports its own module only (so the core CLI never pulls in the server or the evaluator)."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys

from slotvla.cli import COMMANDS


def _modules_after(code: str) -> tuple[str, set[str]]:
    """Run `code` in a fresh interpreter -> (its stdout before the last line, modules it imported)."""
    script = (
        "import sys, json\nbefore = set(sys.modules)\n"
        f"{code}\n"
        "print(json.dumps(sorted(set(sys.modules) - before)))\n"
    )
    env = {**os.environ, "COLUMNS": "1000"}  # argparse wraps help to the terminal's width
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True,
                          env=env)
    *out, last = done.stdout.rstrip("\n").split("\n")
    return "\n".join(out), set(json.loads(last))


def test_help_lists_every_command_and_imports_nothing_beyond_the_standard_library():
    out, imported = _modules_after(
        "from slotvla.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass"
    )
    listed = " ".join(out.split())  # argparse puts a long name's help on the next line
    for name, entry in COMMANDS.items():
        assert f" {name} {entry.help} " in listed, f"`slotvla --help` does not list {name} with its help"
    roots = {m.split(".")[0] for m in imported}
    assert roots - set(sys.stdlib_module_names) == {"slotvla"}, sorted(roots - set(sys.stdlib_module_names))
    assert {m for m in imported if m.startswith("slotvla")} == {"slotvla", "slotvla.cli"}


def test_the_info_parser_imports_neither_the_server_nor_the_evaluator_nor_grpc():
    _, imported = _modules_after(
        "from slotvla.cli import build_parser\n"
        "args = build_parser('info').parse_args(['info', '--variant', 'oc', '--json'])\n"
        "assert args._module.__name__ == 'slotvla.commands.info'"
    )
    assert "slotvla.commands.info" in imported
    for heavy in ("slotvla_server", "slotvla_eval", "grpc", "torch"):
        assert not {m for m in imported if m == heavy or m.startswith(heavy + ".")}, f"{heavy} was imported"


def test_each_command_module_says_the_help_line_the_registry_lists():
    for name, entry in COMMANDS.items():
        module = importlib.import_module(entry.module)
        assert entry.help == module.HELP, f"slotvla {name}: the registry and {entry.module}.HELP disagree"
        assert callable(module.add_arguments) and callable(module.run)
