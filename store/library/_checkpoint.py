"""Named points of a library write where a test can stop the process (kill -9 tests).

Ingest passes :func:`checkpoint` at fixed points of its progress: a file handed to its
preparer (``prepare``), a frames file complete on disk but not yet in the catalog
(``frames-written``; durable already, or left under its temporary name by a pool worker),
the writer's fsync and rename of workers' frames files before a commit
(``frames-durable``), a batch's rows inserted with the transaction still open
(``commit``), a batch committed (``committed``).  Normally this is one environment lookup.
With ``MOTIONLIB_TEST_PAUSE=POINT@N[,POINT@N...]`` set, the process that reaches ``POINT``
for the ``N``-th time writes a JSON marker file (``MOTIONLIB_TEST_MARKER``) and then
sleeps until it is killed, so a test kills it at a point defined by progress rather than
by the clock (tests/store/ingest/test_ingest_robustness.py).  Counts are per process: the writer
counts ``frames-durable``, ``commit`` and ``committed``, each worker its own ``prepare`` and
``frames-written``.
"""

from __future__ import annotations

import json
import os
import time

PAUSE_ENV = "MOTIONLIB_TEST_PAUSE"
MARKER_ENV = "MOTIONLIB_TEST_MARKER"

POINTS = ("prepare", "frames-written", "frames-durable", "commit", "committed")

_counts: dict[str, int] = {}


def checkpoint(point: str) -> None:
    """Count ``point`` and, when a test asked to stop there, pause until killed."""
    wanted = os.environ.get(PAUSE_ENV)
    if not wanted:
        return
    n = _counts[point] = _counts.get(point, 0) + 1
    if f"{point}@{n}" not in wanted.split(","):
        return
    marker = os.environ.get(MARKER_ENV)
    if marker:
        tmp = f"{marker}.{os.getpid()}.tmp"
        with open(tmp, "w") as f:
            json.dump({"point": point, "n": n, "pid": os.getpid()}, f)
        os.replace(tmp, marker)  # the test sees the whole marker or none
    while True:  # the test kills this process here
        time.sleep(3600)
