"""Ctrl-C without a crash: SIGINT is deferred while FMU code runs and raised between steps.

The FMUs run inside this process through pythonfmu's binary. A ``KeyboardInterrupt`` raised by
Python's default SIGINT handler lands wherever the interpreter happens to be, very likely inside
an FMU method the binary called; the FMU then reports fmi2Fatal and the host gets an FMU error
instead of the interrupt. So, while a master steps (and while an api run builds and frees its
FMUs), SIGINT only sets a flag; :func:`steps` checks it between communication steps and raises
:class:`RunInterrupted` (a ``KeyboardInterrupt``) from the master's own code, at a point where
every FMU call has returned. The master's ``close()`` then frees the FMUs normally.

    with deferred_sigint():            # nestable; a no-op off the main thread or under a foreign handler
        for k in steps(range(n), time_at):   # raises RunInterrupted(time_at(k)) once SIGINT came
            ...

A SIGINT that arrives after the last check raises ``KeyboardInterrupt`` when the outermost
``deferred_sigint`` ends. A second SIGINT while one is pending is kept as one.

SIGTERM: :func:`raise_on_sigterm` (the command line calls it) makes SIGTERM raise
``KeyboardInterrupt`` like SIGINT (so every ``finally`` runs: temporary folders are removed) and
is deferred the same way; :data:`last_signal` tells which signal it was (exit status 128 + it).
"""

from __future__ import annotations

import contextlib
import signal
import threading

from fobiped_fmu.errors import RunInterrupted

_pending: list[int] = []  # signals received while deferred (at most one kept)
_depth = [0]  # nesting of deferred_sigint blocks that installed (or inherited) our handler
last_signal = [signal.SIGINT]  # the signal behind the last interrupt


def _raise(signum, frame):
    last_signal[0] = signum
    raise KeyboardInterrupt(signal.Signals(signum).name)


def raise_on_sigterm() -> None:
    """SIGTERM raises KeyboardInterrupt (deferred inside :func:`deferred_sigint`); main thread only."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise)


def _handler(signum, frame):
    last_signal[0] = signum
    if not _pending:
        _pending.append(signum)


@contextlib.contextmanager
def deferred_sigint():
    """Within the block SIGINT sets a flag (see :func:`steps`) instead of raising anywhere."""
    if _depth[0]:
        _depth[0] += 1
        try:
            yield
        finally:
            _depth[0] -= 1
        return
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers live in the main thread only
        return
    ours = [s for s in (signal.SIGINT, signal.SIGTERM) if signal.getsignal(s) in (signal.default_int_handler, _raise)]
    if not ours:
        yield  # someone else handles SIGINT: leave it alone
        return
    _pending.clear()
    old = {s: signal.signal(s, _handler) for s in ours}
    _depth[0] = 1
    failed = True
    try:
        yield
        failed = False
    finally:
        _depth[0] = 0
        for s, h in old.items():
            signal.signal(s, h)
        late = bool(_pending)
        _pending.clear()
        if late and not failed:
            raise KeyboardInterrupt("interrupted")


def check(t: float) -> None:
    """Raise RunInterrupted(t) if a SIGINT arrived since the last check."""
    if _pending:
        signum = _pending.pop()
        raise RunInterrupted(t, signum)


def steps(ks, time_at, bar=None):
    """Iterate ``ks`` inside :func:`deferred_sigint`, raising RunInterrupted(time_at(k)) before
    step k once a SIGINT came (closing the progress ``bar`` first, so the message comes after it)."""
    with deferred_sigint():
        for k in ks:
            if _pending:
                if bar is not None:
                    bar.close()
                check(time_at(k))
            yield k
