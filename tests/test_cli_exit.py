"""The command line's exit after a command that succeeded: flushed and at once when no other
thread is alive (`app.cli._exit_at_once`), the interpreter's usual exit otherwise."""

from __future__ import annotations

import subprocess
import sys

SCRIPT = r"""
import sys, threading
from app.cli import _exit_at_once
if sys.argv[1] == "thread":
    stop = threading.Event()
    threading.Thread(target=stop.wait, args=(0.5,)).start()  # not a daemon: exit waits
sys.stdout.write("buffered, not yet flushed")
_exit_at_once()
sys.stdout.write(" | normal exit")
"""


def _run(mode: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, timeout=60
    )


def test_alone_it_flushes_and_exits_with_zero_at_once() -> None:
    proc = _run("alone")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "buffered, not yet flushed"


def test_with_another_thread_alive_it_leaves_the_exit_to_the_interpreter() -> None:
    proc = _run("thread")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "buffered, not yet flushed | normal exit"
