"""The user-facing error classes, in one dependency-free module.

The CLI prints a ``UserError`` as one line per message (``segwalk: error: ...``) and exits 2,
without a traceback. Modules raise these and import them from here; the older homes
(``segwalk_mjx.sweep.config`` and ``segwalk_mjx.control.params``) re-export them.
"""

from __future__ import annotations


class UserError(Exception):
    """An error in what the user asked for: reported as one line per message, exit code 2."""

    def __init__(self, messages):
        if isinstance(messages, str):
            messages = [messages]
        self.messages = list(messages)
        super().__init__("; ".join(self.messages))


class SweepError(UserError):
    """A sweep file that does not validate; ``messages`` lists every error."""


class ParameterError(ValueError):
    """A controller parameter outside its allowed range.

    A ``ValueError`` (not a ``UserError``) because library callers pass parameters directly;
    the sweep loader turns it into a ``SweepError`` naming the field and the case.
    """


class ChunkError(RuntimeError):
    """A chunk whose results could not be computed (e.g. a metric raised).

    The run stops at once, the chunk is not marked done, and ``segwalk resume`` simulates it
    again. The CLI prints the message as one line and exits 1.
    """
