"""Ctrl-C and SIGTERM for the command line: stop with one line, record the session, exit.

Python runs signal handlers only between bytecodes of the main thread, so two cases need help:

- the main thread is inside a long C call (XLA compiling, ``BlockUntilReady`` on a chunk): the
  handler would run only when it returns, tens of seconds later. A watcher thread learns of the
  signal through ``signal.set_wakeup_fd`` (written by the C-level handler at once) and, when the
  main thread has not reacted within ``grace_s``, runs the registered stop callbacks (they record
  the session in the manifest), prints the line and ends the process with ``os._exit``. The
  results directory is safe to leave at any instant: every file is written atomically.
- the handler ran inside a garbage-collection callback or ``__del__``, where Python prints
  "Exception ignored in ..." and drops the exception (JAX's ``_xla_gc_callback`` does this during
  imports): :func:`sys.unraisablehook` sees the dropped :class:`Interrupted` and raises the
  signal again, so it lands in ordinary code.

A second signal while stopping forces the exit at once. Use :func:`installed` around the CLI's
work; library code registers what a forced stop must save with :func:`on_stop`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread for SIGINT or SIGTERM."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def describe(signum: int) -> str:
    return "interrupted (Ctrl-C)" if signum == signal.SIGINT else f"terminated ({signal.Signals(signum).name})"


class _State:
    def __init__(self):
        self.lock = threading.Lock()
        self.signum: int | None = None  # first signal received
        self.handled = threading.Event()  # the Python handler ran in the main thread
        self.self_raised = 0  # wakeup bytes caused by our own re-raise, not by the user
        self.callbacks: dict[int, object] = {}
        self.next_id = 0
        self.message = None  # signum -> the one line to print
        self.printed = False
        self.active = False


_state = _State()


def on_stop(callback) -> int:
    """Register ``callback(signum)`` to run if the process is stopped by force; returns a handle."""
    with _state.lock:
        _state.next_id += 1
        _state.callbacks[_state.next_id] = callback
        return _state.next_id


def remove(handle: int) -> None:
    with _state.lock:
        _state.callbacks.pop(handle, None)


def print_once(line: str) -> None:
    """Print the stop line on stderr unless it was printed already (by the watcher or the CLI)."""
    with _state.lock:
        if _state.printed:
            return
        _state.printed = True
    with contextlib.suppress(Exception):
        if sys.stderr.isatty():
            sys.stderr.write("\n")  # end a progress-bar line
        sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _handler(signum, frame):
    with _state.lock:
        first = _state.signum is None
        if first:
            _state.signum = signum
    if not first and _state.handled.is_set():
        return  # already stopping; the watcher forces the exit on a second signal
    _state.handled.set()
    raise Interrupted(_state.signum)


def _unraisable(previous):
    def hook(unraisable):
        if isinstance(unraisable.exc_value, Interrupted) and _state.active:
            # Dropped inside a gc callback or __del__: deliver it again, to ordinary code.
            _state.handled.clear()
            with _state.lock:
                _state.self_raised += 1
            signal.raise_signal(unraisable.exc_value.signum)
            return
        previous(unraisable)

    return hook


def _force(signum: int) -> None:
    with _state.lock:
        callbacks = list(_state.callbacks.values())
    for cb in callbacks:
        with contextlib.suppress(BaseException):
            cb(signum)
    if _state.message is not None:
        with contextlib.suppress(BaseException):
            print_once(_state.message(signum))
    with contextlib.suppress(BaseException):
        sys.stdout.flush()
    os._exit(128 + signum)


def _watch(read_fd: int, grace_s: float, hard_s: float):
    signals_seen = 0
    first_at = None
    while True:
        try:
            data = os.read(read_fd, 64)
        except OSError:
            return
        if not data:
            return  # pipe closed: uninstalled
        for byte in data:
            if byte not in SIGNALS:
                continue
            with _state.lock:
                if _state.self_raised:
                    _state.self_raised -= 1
                    continue
            signals_seen += 1
            if first_at is None:
                first_at = time.monotonic()
        if first_at is None:
            continue
        if signals_seen >= 2:
            _force(_state.signum or signal.SIGINT)
        # Wait for the main thread to react; it may be inside a long C call.
        if not _state.handled.wait(grace_s):
            _force(_state.signum or signal.SIGINT)
        # It reacted: give its cleanup time, but not for ever (a C call may block it again).
        threading.Thread(target=_deadline, args=(hard_s,), daemon=True).start()


def _deadline(hard_s: float):
    time.sleep(hard_s)
    if _state.active:
        _force(_state.signum or signal.SIGINT)


@contextlib.contextmanager
def installed(message=None, grace_s: float = 2.0, hard_s: float = 20.0):
    """Handle SIGINT and SIGTERM while the block runs (main thread only; elsewhere a no-op).

    ``message(signum)`` gives the line a forced stop prints. Restores the previous handlers,
    wakeup fd and unraisable hook on exit, so in-process callers (tests) are unaffected.
    """
    if threading.current_thread() is not threading.main_thread() or _state.active:
        yield _state
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    old_handlers = {s: signal.getsignal(s) for s in SIGNALS}
    old_wakeup = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    old_hook = sys.unraisablehook
    _state.__init__()
    _state.message = message
    _state.active = True
    for s in SIGNALS:
        signal.signal(s, _handler)
    sys.unraisablehook = _unraisable(old_hook)
    watcher = threading.Thread(target=_watch, args=(read_fd, grace_s, hard_s), name="segwalk-signals", daemon=True)
    watcher.start()
    try:
        yield _state
    finally:
        _state.active = False
        for s, h in old_handlers.items():
            signal.signal(s, h)
        signal.set_wakeup_fd(old_wakeup)
        sys.unraisablehook = old_hook
        os.close(write_fd)  # ends the watcher
        watcher.join(timeout=1.0)
        with contextlib.suppress(OSError):
            os.close(read_fd)
