"""The command line of one Celery worker process (used by the service tests and the load
benchmarks, which start workers of their own). Pure: importing it starts no Celery app."""

from __future__ import annotations

import sys


def worker_command(node: str) -> list[str]:
    """`celery worker` on `workers.celery_app`: one prefork child, INFO logs, node name
    `node@%h`, no gossip or mingle (the workers of a test come and go on their own)."""
    return [
        sys.executable,
        "-m",
        "celery",
        "-A",
        "workers.celery_app",
        "worker",
        "--loglevel=INFO",
        "--concurrency=1",
        "--pool=prefork",
        "-n",
        f"{node}@%h",
        "--without-gossip",
        "--without-mingle",
    ]
