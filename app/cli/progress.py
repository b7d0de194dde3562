"""A progress bar for long commands (rich), quiet when the output is not a terminal."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager


def _quiet(n: int = 1, description: str | None = None) -> None:
    """The step of a progress bar nobody sees."""


@contextmanager
def progress_bar(description: str, total: int) -> Iterator[Callable[..., None]]:
    if not sys.stderr.isatty():
        # rich would draw nothing here either; not importing it saves its start-up
        yield _quiet
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=False,
    ) as prog:
        task = prog.add_task(description, total=total)

        def step(n: int = 1, description: str | None = None) -> None:
            if description:
                prog.update(task, description=description)
            prog.advance(task, n)

        yield step
