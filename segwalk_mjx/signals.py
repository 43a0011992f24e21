"""Ctrl-C and SIGTERM for the command line: stop with one line, record the session, exit.

The handler raises :class:`Interrupted` in the main thread, and the code that catches it calls
:func:`acknowledge`. Python delivers signals only between bytecodes of the main thread, and
the exception does not always arrive, so a watcher thread (woken at once through
``signal.set_wakeup_fd``) makes sure a stop happens:

- the main thread is inside a long C call (XLA compiling, ``BlockUntilReady`` on a chunk), so
  the handler cannot run for tens of seconds: after ``grace_s`` the watcher runs the callbacks
  registered with :func:`on_stop` (they record the session in the manifest), prints the line
  and ends the process with ``os._exit``. Leaving at any instant is safe: every results file
  is written atomically and a torn ledger line is repaired on resume.
- the exception was swallowed: raised inside a gc callback or ``__del__`` ("Exception ignored
  in: _xla_gc_callback", seen during JAX's imports; :func:`sys.unraisablehook` tells us), or
  caught by a library's ``except BaseException`` (trimesh guards its optional imports that way,
  and MJX imports trimesh): no acknowledgement within ``ack_s``, so the watcher raises the
  signal again (``_thread.interrupt_main``) until it lands in ordinary code.

While :func:`installed` is entered with ``defer=True`` (the CLI's imports and argument
parsing, where nothing is saved yet) the handler raises nothing: the watcher ends the process
at once. An exception raised halfway through a C extension's import leaves it broken
("ImportError: initialization failed", even a segfault later) and libraries report it as
something else.

A second signal after the first was acknowledged forces the exit at once. Without
:func:`installed` (library use) nothing here is active.
"""

from __future__ import annotations

import _thread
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
        self.raised_at: float | None = None  # when the handler last raised (None: not since the signal)
        self.lost = False  # the unraisable hook saw our exception dropped
        self.acked = threading.Event()  # our code caught it and is stopping
        self.self_raised = 0  # wakeup bytes caused by our own re-raise, not by the user
        self.callbacks: dict[int, object] = {}
        self.next_id = 0
        self.message = None  # signum -> the one line to print
        self.printed = False
        self.active = False
        self.defer = False  # record signals, raise nothing: the watcher exits at once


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


def pending() -> int | None:
    """The signal being handled but not yet caught by our code (None: none)."""
    return _state.signum if _state.active and not _state.acked.is_set() else None


def end_deferral() -> None:
    """Leave the ``defer`` phase; raises :class:`Interrupted` now for a signal that came during it."""
    _state.defer = False
    if pending() is not None:
        _state.raised_at = time.monotonic()
        raise Interrupted(_state.signum)


def acknowledge() -> None:
    """Called where an :class:`Interrupted` is caught: from here on the stop is under way."""
    _state.acked.set()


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
        if _state.signum is None:
            _state.signum = signum
    if _state.acked.is_set() or _state.defer:
        return  # already stopping, or nothing to unwind: the watcher ends the process
    _state.raised_at = time.monotonic()
    raise Interrupted(_state.signum)


def _unraisable(previous):
    def hook(unraisable):
        if isinstance(unraisable.exc_value, Interrupted) and _state.active:
            _state.lost = True  # dropped in a gc callback or __del__: the watcher raises it again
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


def _read_signals(read_fd: int) -> int | None:
    """Block until the pipe has bytes; the number of user signals among them (None: closed)."""
    try:
        data = os.read(read_fd, 64)
    except OSError:
        return None
    if not data:
        return None
    count = 0
    for byte in data:
        if byte in SIGNALS:
            with _state.lock:
                if _state.self_raised:
                    _state.self_raised -= 1
                    continue
                if _state.signum is None:  # the handler may not have run: the byte says which
                    _state.signum = byte
            count += 1
    return count


def _watch(read_fd: int, grace_s: float, ack_s: float, hard_s: float):
    import select

    while True:  # idle until the first signal
        n = _read_signals(read_fd)
        if n is None:
            return
        if n:
            break
    since = time.monotonic()  # start of the current wait for the handler
    while not _state.acked.is_set():
        if _state.defer:
            _force(_state.signum or signal.SIGINT)
        ready, _, _ = select.select([read_fd], [], [], 0.05)
        if ready:
            n = _read_signals(read_fd)
            if n is None:
                return
            if n and _state.raised_at is not None:
                since = time.monotonic()  # a new signal, raised again by the handler
        now = time.monotonic()
        raised = _state.raised_at
        if raised is None and now - since > grace_s:
            _force(_state.signum or signal.SIGINT)  # the main thread is stuck in C
        if raised is not None and (_state.lost or now - raised > ack_s):
            # Raised but not caught by us: swallowed somewhere. Raise it again.
            _state.lost = False
            _state.raised_at = None
            since = now
            with _state.lock:
                _state.self_raised += 1  # interrupt_main writes the signal's byte too
            _thread.interrupt_main(_state.signum)
    # Stopping: a second signal forces the exit, and so does a cleanup that hangs.
    deadline = time.monotonic() + hard_s
    while _state.active:
        ready, _, _ = select.select([read_fd], [], [], 0.2)
        if ready:
            n = _read_signals(read_fd)
            if n is None:
                return
            if n:
                _force(_state.signum or signal.SIGINT)
        if time.monotonic() > deadline:
            _force(_state.signum or signal.SIGINT)


@contextlib.contextmanager
def installed(message=None, grace_s: float = 2.0, ack_s: float = 0.5, hard_s: float = 30.0, defer: bool = False):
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
    _state.defer = defer
    _state.active = True
    for s in SIGNALS:
        signal.signal(s, _handler)
    sys.unraisablehook = _unraisable(old_hook)
    watcher = threading.Thread(
        target=_watch, args=(read_fd, grace_s, ack_s, hard_s), name="segwalk-signals", daemon=True
    )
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
