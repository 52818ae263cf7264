"""The one thing the peer scripts share: their stdout carries only the JSON report.

Peers print from C (pybullet's banners go to fd 1 through C stdio, whose buffer is flushed at
exit, after Python's), so taking fd 1 over before the peer is imported keeps them out of it:
everything else written to fd 1 lands on stderr, and the report goes to a copy of the real stdout.
Standard library only: it runs in the peers' venvs.
"""

from __future__ import annotations

import json
import os
import sys


def take_stdout():
    """A file on the real stdout; fd 1 (Python's and C's stdout) now writes to stderr."""
    sys.stdout.flush()
    report = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    return report


def emit(report, doc: dict) -> None:
    """Write the report as one JSON line and flush it."""
    report.write(json.dumps(doc) + "\n")
    report.flush()
