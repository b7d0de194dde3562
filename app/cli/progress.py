"""A progress bar for long commands (rich) on a terminal; one plain line elsewhere."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def progress_bar(description: str, total: int) -> Iterator[Callable[..., None]]:
    """A bar on the terminal that `step()` advances. Where standard output is no terminal (a
    pipe, a file, a log) one plain line at the end instead, ``<description> <done>/<total>``,
    without rich (its import and refresh thread: 0.06 s of `roadgrade estimate`'s start)."""
    if not sys.stdout.isatty():
        done, label = 0, description

        def count(n: int = 1, description: str | None = None) -> None:
            nonlocal done, label
            done += n
            label = description or label

        yield count
        print(f"{label} {done}/{total}", flush=True)
        return
    # imported here: a command's --help, or a command without a bar, does not pay for rich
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
