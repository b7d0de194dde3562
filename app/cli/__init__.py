"""The `roadgrade` command line (typer). Each command group lives in its own module."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys

# typer's rich help formatting imports rich's markdown renderer, a quarter of a second that
# every `roadgrade --help` would pay; click's plain help says the same. TYPER_USE_RICH=1 turns
# it back on (typer reads the variable when it is imported, so this comes first).
os.environ.setdefault("TYPER_USE_RICH", "0")

import typer

app = typer.Typer(
    name="roadgrade",
    help=(
        "Road grade from crowd-sourced smartphone traces.\n\n"
        "Examples:\n\n"
        "  roadgrade simulate --scenario paper --seed 1 --out world/\n\n"
        "  roadgrade estimate --roads world/roads.geojson --dem world/dem.tif "
        "--out grades.geojson world/trips/*.json.gz\n\n"
        "  roadgrade serve --port 8000"
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

_DEBUG = False

# What `pip install 'roadgrade[service]'` brings (pyproject.toml); the batch commands need none.
SERVICE_MODULES = ("fastapi", "uvicorn", "pydantic_settings", "sqlalchemy", "alembic", "httpx")


class MissingExtraError(RuntimeError):
    """A command needs an optional dependency group that is not installed."""


def require_service(command: str) -> None:
    """Refuse `command` in one line when the service extra is not installed (no traceback)."""
    missing = []
    for name in SERVICE_MODULES:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):  # ValueError: a module known to be absent
            found = False
        if not found:
            missing.append(name)
    if missing:
        raise MissingExtraError(
            f"`roadgrade {command}` needs the service extra, which is not installed "
            f"(no {', '.join(missing)}): pip install 'roadgrade[service]'"
        )


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors."),
) -> None:
    global _DEBUG
    _DEBUG = debug


def _register() -> None:
    # Command modules register themselves on `app` when imported.
    from app.cli import commands  # noqa: F401


def _click_exceptions() -> tuple[type[Exception], ...]:
    """Usage errors come from typer's own copy of click (typer >= 0.29) or from click."""
    kinds: list[type[Exception]] = []
    try:
        from typer._click.exceptions import ClickException as TyperClickException

        kinds.append(TyperClickException)
    except ImportError:
        pass
    import click

    kinds.append(click.exceptions.ClickException)
    return tuple(kinds)


def _exit_at_once() -> None:
    """After a command that succeeded with no other thread left: flush and leave without the
    interpreter's teardown (tearing down scipy's modules and an hour-long trip's arrays takes
    0.15 s of `roadgrade estimate`; the operating system frees the memory anyway). Atexit
    handlers are skipped, so only where no thread could still be working; logging is flushed."""
    import threading

    if (
        threading.active_count() > 1
        or sys.gettrace() is not None  # a debugger, or coverage: their data is saved at exit
        or "coverage" in sys.modules
        or os.environ.get("ROADGRADE_NO_FAST_EXIT")
    ):
        return
    if "logging" in sys.modules:
        sys.modules["logging"].shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # closed or broken: nothing to say
            stream.flush()
    os._exit(0)


def main() -> None:
    """Console-script entry point: errors are one clear line unless --debug is given."""
    _register()
    try:
        rc = app(standalone_mode=False)
        if isinstance(rc, int) and rc:
            sys.exit(rc)  # click returns a raised Exit's code when not standalone
        _exit_at_once()
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        sys.exit(130)
    except Exception as exc:  # the CLI's single place that turns errors into messages
        if isinstance(exc, _click_exceptions()):
            # a usage error: one line too, with the exit code click gives it (2)
            typer.echo(f"error: {exc.format_message()} (try --help)", err=True)  # type: ignore[attr-defined]
            sys.exit(exc.exit_code)  # type: ignore[attr-defined]
        if _DEBUG or "--debug" in sys.argv or os.environ.get("ROADGRADE_DEBUG"):
            raise
        typer.echo(f"error: {exc}", err=True)
        sys.exit(1)
