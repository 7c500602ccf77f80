"""Every workaround for the pythonfmu (0.7.0) and pythonfmu3 (0.3.4) binaries, in one place.

The FMUs run inside the host's Python process, through the C++ binary that pythonfmu (FMI 2.0
co-simulation) or pythonfmu3 (FMI 3.0 Model Exchange) copies into each FMU. Read from that binary's
source (``PySlaveInstance.cpp`` of both projects, the versions below) and measured here:

1. **Globals stolen at each instantiation** (pythonfmu 0.7.0 only). ``findClass`` re-executes the
   FMU script with the module's ``__dict__`` (``PyModule_GetDict``: a *borrowed* reference) and
   then ``Py_DECREF``s it. :func:`pin_script_globals` gives the reference back (the script's top
   level runs once per instantiation). pythonfmu3 imports the script once: no such bug.
2. **Double release after a Python exception** (both). Any exception leaving a method the binary
   calls goes to ``handle_py_exception``, which runs ``cleanPyObject()``: ``Py_XDECREF`` of the
   class, the instance and the log queue *without clearing the pointers*; ``fmi2FreeInstance``
   (the destructor) releases them again. Without compensation the instance can be freed while
   the host still uses it (the next ``doStep`` segfaults) and the class's count goes negative
   (a later ``gc.collect()`` segfaults). :func:`balance_fatal` adds one reference to each, just
   before the exception leaves; :func:`guarded` / :func:`binary_call` do it for a whole method,
   for *any* ``BaseException`` (a ``KeyboardInterrupt`` raised inside a step included).
   Exception: the constructor. An exception in ``__init__`` releases only the class (the
   instance does not exist) and the destructor never runs: balanced by the binary, so
   ``__init__`` must *not* call :func:`balance_fatal`.
3. **State (de)serialisation through the class.** ``_fmu_state_to_bytes`` and
   ``_fmu_state_from_bytes`` are called on the *class* (``pClass_``), yet an exception there
   still releases the calling *instance*, which those methods cannot know: they must never raise.
   :func:`decode_state` and :func:`encode_state` turn a failure into an :class:`InvalidState`
   that ``_set_fmu_state`` (an instance method, guarded) rejects with an error.
4. **Statuses.** Both binaries map every Python exception to fmi2Fatal / fmi3Fatal (the
   ``std::exception`` -> Error branch of ``fmi2.cpp`` is unreachable from Python) and have no
   other status, except ``doStep`` returning False -> fmi2Discard. Recoverable misuse therefore
   returns Fatal (after an error-status log naming the call), and thanks to (2) the instance stays
   usable; a rejected step returns Discard (docs/architecture.md, "Statuses").

5. **The interpreter-state holder released twice at process exit** (both). Each binary keeps a
   static ``std::shared_ptr<PyState>``, created at the first instantiation. At ``exit()`` the C++
   exit handlers destroy it (freeing the 128-byte PyState block), then the library's
   ``__attribute__((destructor)) onLibraryUnload`` assigns ``nullptr`` to the destroyed pointer
   and decrements a count inside the freed block. pythonfmu's library stays mapped after fmpy's
   ``freeInstance`` (measured in ``/proc/self/maps``; pythonfmu3's was unmapped in the same check,
   so there only an instance still alive at exit exposes it), so every process that instantiated
   a co-simulation FMU and exits normally writes into freed heap memory: measured under valgrind ("Invalid
   read of size 4 ... finalizePythonInterpreter ... inside a block of size 128 free'd by
   __run_exit_handlers"); the glibc abort "corrupted double-linked list" it causes was seen in 1 of
   20 runs of a malformed-state probe, and in CI. :func:`release_holder_at_exit` registers, from
   the FMU's own ``__init__``, a Python exit function that calls the library's exported
   ``finalizePythonInterpreter`` while everything is still alive; the two destructors then find an
   empty pointer. Only in a Python host, on the main thread (in a non-Python host the binary
   initialised Python on its own thread, and Python's exit functions run from inside that
   destructor chain, where calling back into the library would deadlock on the loader's lock).

Each workaround depends on the exact binary, so :func:`require` refuses any other version than
the one measured (:data:`MEASURED`). This module imports neither pythonfmu nor pythonfmu3 (the
Model Exchange FMUs do not bundle pythonfmu 0.7.0).
"""

from __future__ import annotations

import atexit
import ctypes
import importlib
import json
import os
import threading
from pathlib import Path
from typing import Any

from fobiped_fmu.errors import UnsupportedVersion

#: the binary versions every workaround here was read from and measured on
MEASURED = {"pythonfmu": "0.7.0", "pythonfmu3": "0.3.4"}


def check_version(package: str, version: str, where: str = "") -> None:
    """Raise :class:`UnsupportedVersion` unless ``version`` is the measured one of ``package``."""
    want = MEASURED[package]
    if version != want:
        raise UnsupportedVersion(
            f"{package} {version}{f' ({where})' if where else ''} is not supported: fobiped_fmu's "
            f"workarounds for its binary's reference-count bugs were measured on {package} {want} only "
            f"(fobiped_fmu.fmi.compat); install {package}=={want}")


def require(package: str) -> None:
    """Check the imported ``package`` (pythonfmu or pythonfmu3) against :data:`MEASURED`."""
    mod = importlib.import_module(package)
    check_version(package, str(getattr(mod, "__version__", "unknown")), getattr(mod, "__file__", "") or "")


def _incref(obj) -> None:
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


def pin_script_globals(script_globals: dict) -> None:
    """Bug 1: call once at the top of every pythonfmu 0.7.0 FMU script with ``globals()``."""
    _incref(script_globals)


def balance_fatal(slave) -> None:
    """Bug 2: one extra reference on the class, the instance and the log queue; call just before
    an exception leaves a method the binary calls (never from ``__init__``)."""
    for obj in (type(slave), slave, slave.log_queue):
        _incref(obj)


def binary_call(method):
    """Decorator: ``method`` (called by the binary on an instance) balances bug 2 on any exception."""

    def call(self, *args):
        try:
            return method(self, *args)
        except BaseException:
            balance_fatal(self)
            raise

    call.__name__ = method.__name__
    call.__qualname__ = getattr(method, "__qualname__", method.__name__)
    call.__doc__ = method.__doc__
    call.__wrapped__ = method
    return call


def guarded(base: type, name: str):
    """``base.name`` (Fmi2Slave's or Fmi3SlaveBase's accessor) wrapped by :func:`binary_call`."""
    method = binary_call(getattr(base, name))
    method.__name__ = name
    method.__doc__ = f"{base.__name__}.{name}, made safe for the binary's double release (compat.binary_call)."
    return method


class InvalidState:
    """What a failed (de)serialisation yields instead of raising (bug 3); ``_set_fmu_state``
    rejects it naming ``reason`` (``interrupted``: a KeyboardInterrupt arrived meanwhile)."""

    __slots__ = ("reason", "interrupted")

    def __init__(self, reason: str, interrupted: bool = False):
        self.reason = reason
        self.interrupted = interrupted

    def __repr__(self) -> str:
        return f"InvalidState({self.reason!r})"


def decode_state(blob: bytes, convert=None) -> Any:
    """``json.loads`` of a serialised state (then ``convert(doc)``), or an :class:`InvalidState`:
    never raises (bug 3)."""
    try:
        doc = json.loads(bytes(blob).decode("utf-8"))
        if not isinstance(doc, dict):
            return InvalidState(f"the serialised FMU state is a JSON {type(doc).__name__}, not an object")
        return convert(doc) if convert is not None else doc
    except KeyboardInterrupt:
        return InvalidState("interrupted while decoding the FMU state", interrupted=True)
    except BaseException as exc:  # noqa: BLE001  (nothing may leave: see bug 3)
        return InvalidState(f"the serialised FMU state ({len(blob)} bytes) cannot be decoded: "
                            f"{type(exc).__name__}: {exc}")


def encode_state(state, to_document) -> bytes:
    """JSON bytes of ``to_document(state)``; on a failure, bytes that decode to an InvalidState
    naming it: never raises (bug 3)."""
    try:
        if isinstance(state, InvalidState):
            return json.dumps({"invalid": state.reason}).encode("utf-8")
        return json.dumps(to_document(state)).encode("utf-8")
    except BaseException as exc:  # noqa: BLE001
        try:
            return json.dumps({"invalid": f"the FMU state could not be serialised: {type(exc).__name__}: {exc}"}
                              ).encode("utf-8")
        except BaseException:  # noqa: BLE001
            return b'{"invalid": "the FMU state could not be serialised"}'


def rejected_state(state) -> str | None:
    """Why a (deserialised) state must be rejected: InvalidState or a document marked invalid."""
    if isinstance(state, InvalidState):
        if state.interrupted:
            raise KeyboardInterrupt(state.reason)
        return state.reason
    if isinstance(state, dict) and "invalid" in state:
        return str(state["invalid"])
    return None


#: the FMU binaries (absolute .so paths) whose interpreter-state holder is released at exit (bug 5)
_HOLDERS: set[str] = set()


def release_holder_at_exit(resources) -> None:
    """Bug 5: register the binary of the FMU whose resources folder is ``resources`` (the slave's
    ``self.resources``) for :func:`release_holders` at interpreter exit. Never raises (it is called
    from ``__init__``, where an exception is balanced by the binary itself)."""
    try:
        if not resources or os.name != "posix":
            return
        # the path as the host may have loaded it, and resolved (a host that followed a symlink)
        found = (Path(resources).parent / "binaries").glob("*/*.so")
        libs = {str(v) for p in found for v in (p.absolute(), p.resolve())}
        if not _HOLDERS and libs:
            atexit.register(release_holders)
        _HOLDERS.update(libs)
    except Exception:  # noqa: BLE001  (a missing fix must not fail an instantiation)
        pass


def release_holders() -> list[str]:
    """Bug 5: call ``finalizePythonInterpreter`` of every registered binary still loaded in this
    process (``dlopen`` with ``RTLD_NOLOAD`` loads nothing new); returns the paths released. Only
    on the process's main thread of a Python host; a no-op elsewhere (see bug 5)."""
    released: list[str] = []
    if threading.current_thread() is not threading.main_thread() or threading.get_native_id() != os.getpid():
        return released
    import _ctypes

    done: set[int] = set()  # library handles released (two spellings of a path: one library)
    for path in sorted(_HOLDERS):
        try:
            lib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_NOW)
        except OSError:
            continue  # not loaded (or gone): nothing to release
        try:
            fn = getattr(lib, "finalizePythonInterpreter", None)
            if fn is not None and lib._handle not in done:
                fn.restype = None
                fn()
                done.add(lib._handle)
                released.append(path)
        finally:
            _ctypes.dlclose(lib._handle)  # the reference RTLD_NOLOAD added
    return released
