"""`roadgrade --help` lists every command, and every command's --help shows an example."""

from __future__ import annotations

from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from app.cli import _register
from app.cli import app as cli_app

_register()
ROOT = typer.main.get_command(cli_app)

# Commands whose modules are not yet updated with an example (owned elsewhere): each is
# expected to fail until its "Example:" line is added, and then this list must shrink.
MISSING_EXAMPLE: set[str] = set()


def command_paths(group: Any, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command and group below `group` (typer's own click, so duck-typed)."""
    paths: list[tuple[str, ...]] = []
    if hasattr(group, "list_commands"):
        ctx = group.context_class(group)
        for name in sorted(group.list_commands(ctx)):
            sub = group.get_command(ctx, name)
            assert sub is not None
            paths.append((*prefix, name))
            paths.extend(command_paths(sub, (*prefix, name)))
    return paths


COMMANDS = command_paths(ROOT)


def help_text(path: tuple[str, ...]) -> str:
    result = CliRunner().invoke(cli_app, [*path, "--help"], terminal_width=200)
    assert result.exit_code == 0, result.output
    return result.output


def test_the_command_tree_is_the_expected_one() -> None:
    top = {p[0] for p in COMMANDS}
    assert {"demo", "estimate", "evaluate", "import", "serve", "simulate", "admin"} <= top
    assert ("import", "sensorlogger") in COMMANDS and ("import", "auto") in COMMANDS


def test_root_help_lists_every_command_and_examples() -> None:
    text = help_text(())
    for name in {p[0] for p in COMMANDS}:
        assert name in text, name
    assert "Example" in text and "--debug" in text


@pytest.mark.parametrize(
    "path",
    [
        pytest.param(
            p,
            marks=pytest.mark.xfail(strict=True, reason="no example in its help yet"),
            id=" ".join(p),
        )
        if " ".join(p) in MISSING_EXAMPLE
        else pytest.param(p, id=" ".join(p))
        for p in COMMANDS
    ],
)
def test_every_command_help_shows_an_example(path: tuple[str, ...]) -> None:
    text = help_text(path)
    assert "Example" in text, text
    assert f"roadgrade {' '.join(path)}" in " ".join(text.split())
