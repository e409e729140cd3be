"""Starting child processes that a test stops with SIGINT, as Ctrl-C in a terminal would.

A runner started with SIGINT ignored (``trap '' INT``, a background job of a script, some CI
runners) passes SIG_IGN on to every child, and Python then installs no KeyboardInterrupt
handler: a child that relies on KeyboardInterrupt for its clean stop would ignore the test's
SIGINT. ``preexec_fn=sigint_default`` gives the child the terminal's default back.
"""

from __future__ import annotations

import signal


def sigint_default() -> None:
    """``preexec_fn`` of a child: SIGINT at its default disposition (Python's KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
