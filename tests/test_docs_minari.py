"""Every ``ocean-bench`` command shown in docs/minari.md parses: its subcommands exist and its options
and arguments are accepted (parsed by the CLI's own parser, not run)."""

import shlex
from pathlib import Path

import pytest
import typer

from ocean_bench.cli import app

DOC = Path(__file__).resolve().parent.parent / "docs" / "minari.md"


def doc_commands() -> list[str]:
    lines, fenced = [], False
    for line in DOC.read_text().splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif fenced and line.startswith("ocean-bench "):
            lines.append(line.split("  #")[0].strip())
    return lines


def parse(argv: list[str]):
    """Resolve ``argv`` through the command groups and parse the leaf command's options; a bad line raises
    click's UsageError (exit code 2; typer ships its own copy of click, so it is matched by that code)."""
    cmd = typer.main.get_command(app)
    ctx = cmd.make_context("ocean-bench", list(argv), resilient_parsing=False)
    while hasattr(cmd, "resolve_command"):  # a group
        # click keeps the subcommand name apart from the rest (``_protected_args`` since 8.2)
        protected = getattr(ctx, "_protected_args", None) or []
        args = [*protected, *ctx.args]
        name, cmd, rest = cmd.resolve_command(ctx, args)
        ctx = cmd.make_context(name, rest, parent=ctx, resilient_parsing=False)
    return cmd


def test_the_doc_shows_commands():
    assert len(doc_commands()) >= 10


@pytest.mark.parametrize("line", doc_commands())
def test_doc_command_parses(line):
    assert not hasattr(parse(shlex.split(line)[1:]), "resolve_command")  # a command, not a group


@pytest.mark.parametrize("argv", [["data", "export", "hopper-random-v2", "--formt", "minari"],
                                  ["run", "suite", "minari", "--dry-runn"], ["data", "exprot", "x"],
                                  ["data", "export", "hopper-random-v2"]])
def test_a_bad_command_does_not_parse(argv):
    with pytest.raises(Exception) as err:
        parse(argv)
    assert getattr(err.value, "exit_code", None) == 2
