"""The slave-adapter protocol: one FMU as the master sees it, behind one error choke point.

The master drives every component through a :class:`Slave`: an object with fmpy's ``FMU2Slave``
methods (``instantiate``, ``setupExperiment``, ``enterInitializationMode``,
``exitInitializationMode``, ``setReal/Integer/Boolean/String``, ``getFMUstate``, ``setFMUstate``,
``freeFMUstate``, ``terminate``, ``freeInstance``), which raise on a non-OK status, plus the raw
calls of the hot loop: ``component`` (the handle) and ``dll.fmi2DoStep/SetReal/SetInteger/
SetBoolean/GetReal/GetInteger/GetBoolean`` with the FMI 2.0 C signatures, returning the status.
Two implementations: fmpy's ``FMU2Slave`` (an FMI 2.0 co-simulation FMU, made by
:func:`open_slave`) and :class:`fobiped_fmu.cosim.me.MeDriver` (an FMI 3.0 Model Exchange FMU
integrated by the master's process; a system's ``make_slave`` hook returns it).

:class:`Block` wraps one slave with its transfer plan (value references and buffers built once;
one Set call per type, one doStep, one Get call per type; Integer/Boolean inputs sent only when
their store changed since they were last sent) and is the **one error choke point**: every call
that can fail goes through :meth:`Block.call` (an fmpy method that raises) or
:meth:`Block.check` (a raw status > fmi2Warning), and both raise :class:`FmuStepError` from
:meth:`Block.error`, naming the component, the call, the time and the FMU's last log messages.
"""

from __future__ import annotations

import ctypes
from typing import Any, Callable, Protocol

import numpy as np

from fobiped_fmu.errors import FmuStepError

_C_TYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int}
NP_TYPES = {"Real": np.float64, "Integer": np.int32, "Boolean": np.int32}
TYPES = ("Real", "Integer", "Boolean")
_STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]
_OP_SET, _OP_SET_DISCRETE, _OP_STEP, _OP_GET = 0, 1, 2, 3   # fobiped_fmu.cosim.compiled's op kinds


def _c_address(fn) -> int | None:
    """The address of a ctypes foreign function (an FMU's fmi2* entry), else None (a Python
    callable: an ME driver's or an instrumented dll's)."""
    if isinstance(fn, ctypes._CFuncPtr):
        return ctypes.cast(fn, ctypes.c_void_p).value
    return None


class OpSpec:
    """What an op closure does, for fobiped_fmu.cosim.compiled: ``fields`` (the C op's fields:
    kind, function address, instance, value references, buffers) and ``fail(status, t)``, which
    raises as the closure does. ``keep`` holds the arrays the addresses point into."""

    __slots__ = ("fields", "fail", "keep")

    def __init__(self, fields: dict, fail: Callable, keep: tuple = ()):
        self.fields, self.fail, self.keep = fields, fail, keep


def _spec(kind: int, fn, handle, call: str, check, keep: tuple = (), **fields) -> OpSpec | None:
    address = _c_address(fn)
    if address is None:
        return None

    def fail(status, t):
        check(status, call, t)

    return OpSpec(dict(kind=kind, fn=address, comp=handle, **fields), fail, keep)


class Slave(Protocol):  # pragma: no cover - documentation of the adapter protocol
    component: Any
    dll: Any

    def instantiate(self, callbacks=None, loggingOn=False): ...
    def setupExperiment(self, tolerance=None, startTime=0.0, stopTime=None): ...
    def enterInitializationMode(self): ...
    def exitInitializationMode(self): ...
    def setReal(self, vr, values): ...
    def setInteger(self, vr, values): ...
    def setBoolean(self, vr, values): ...
    def setString(self, vr, values): ...
    def getFMUstate(self): ...
    def setFMUstate(self, state): ...
    def freeFMUstate(self, state): ...
    def terminate(self): ...
    def freeInstance(self): ...


def open_slave(system, name: str, md, unzip_dir: str, log, callbacks) -> Slave:
    """The slave of component ``name``: the system's ``make_slave`` hook's (an ME driver), else an
    fmpy FMU2Slave; instantiated with the master's callbacks (logging on)."""
    make_slave = getattr(system, "make_slave", None)
    slave = make_slave(name, md, unzip_dir, log) if make_slave is not None else None
    if slave is None:
        from fmpy.fmi2 import FMU2Slave

        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                          modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    slave.instantiate(callbacks=callbacks, loggingOn=True)
    return slave


class Block:
    """One instantiated FMU, its transfer plan and its error reporting (see the module docstring).

    ``set_inputs(t, h)``, ``do_step(t, h)`` and ``get_outputs(t, h)`` are the three operations an
    algorithm orders (fobiped_fmu.cosim.algorithms); ``ops`` gives each of them as a list of
    one-FMI-call functions ``f(t, h)``.
    """

    def __init__(self, name: str, slave: Slave, feedthrough: bool, log):
        self.name = name
        self.slave = slave
        self.handle = slave.component
        self.feedthrough = feedthrough
        self.log = log
        dll = slave.dll
        self._do_step = dll.fmi2DoStep
        self._setters = {"Real": dll.fmi2SetReal, "Integer": dll.fmi2SetInteger, "Boolean": dll.fmi2SetBoolean}
        self._getters = {"Real": dll.fmi2GetReal, "Integer": dll.fmi2GetInteger, "Boolean": dll.fmi2GetBoolean}
        # Integer/Boolean inputs: their type's whole store as last sent (bytes); a discrete input
        # group is sent again only when that store has changed since (cleared when states are set)
        self.sent: dict[str, bytes] = {}
        self._valid: list[np.ndarray] = []  # the compiled plan's "sent" flags (compiled.py), cleared with sent
        self.set_ops: list[Callable] = []   # one per input type
        self.get_ops: list[Callable] = []   # one per output type

    # ------------------------------------------------------------------ the error choke point
    def messages(self) -> str:
        msgs = [m for (inst, st, cat, m) in self.log if inst == self.name and st >= 1]
        return ("; FMU log: " + " | ".join(msgs[-5:])) if msgs else ""

    def error(self, what: str) -> FmuStepError:
        """The FmuStepError of this block: ``<name>: <what>`` and the FMU's last log messages."""
        return FmuStepError(f"{self.name}: {what}{self.messages()}")

    def check(self, status, call: str, t: float) -> None:
        """A raw call's status: > fmi2Warning raises, naming the status and the time."""
        if status is not None and status > 1:
            label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
            raise self.error(f"{call} returned fmi2{label.capitalize()} at t = {t!r}")

    def call(self, what: str, fn: Callable, *args, **kwargs):
        """``fn(*args, **kwargs)`` (an fmpy method that raises on a non-OK status); any exception
        becomes this block's FmuStepError ``<name>: <what>: <exception>``."""
        try:
            return fn(*args, **kwargs)
        except FmuStepError:
            raise
        except Exception as exc:
            raise self.error(f"{what}: {exc}") from None

    # ------------------------------------------------------------------ transfer plan
    def add_inputs(self, typ: str, vrs: list[int], store: np.ndarray, idx: np.ndarray) -> None:
        """Inputs of one type, gathered from ``store[idx]``: one Set call (see the module docstring)."""
        n = len(vrs)
        cvrs = (ctypes.c_uint * n)(*vrs)
        setter, handle, check = self._setters[typ], self.handle, self.check
        call = f"fmi2Set{typ}"
        idx = np.ascontiguousarray(idx, dtype=np.intp)
        if np.array_equal(idx, np.arange(idx[0], idx[0] + n)):
            # contiguous sources (e.g. plant.q[1..n] -> fsmc.q[1..n]): no gather
            take = buf = None
            ptr = ctypes.cast(store.ctypes.data + int(idx[0]) * store.itemsize, ctypes.POINTER(_C_TYPES[typ]))
        else:
            buf = np.zeros(n, dtype=NP_TYPES[typ])
            take = store.take
            ptr = buf.ctypes.data_as(ctypes.POINTER(_C_TYPES[typ]))
        # the same call for the compiled plan (fobiped_fmu.cosim.compiled): the same buffers
        last, valid = np.zeros(store.nbytes, dtype=np.uint8), np.zeros(1, dtype=np.int32)
        discrete = typ != "Real"
        if discrete:
            self._valid.append(valid)
        spec = _spec(_OP_SET_DISCRETE if discrete else _OP_SET, setter, handle, call, check,
                     (cvrs, store, idx, buf, last, valid), elem=store.itemsize,
                     vrs=ctypes.addressof(cvrs), n=n, store=store.ctypes.data,
                     idx=None if take is None else idx.ctypes.data,
                     buf=ctypes.cast(ptr, ctypes.c_void_p).value,
                     last=last.ctypes.data, store_bytes=store.nbytes, valid=valid.ctypes.data)
        if typ == "Real":
            if take is None:
                def op(t, h):
                    st = setter(handle, cvrs, n, ptr)
                    if st > 1:
                        check(st, call, t)
            else:
                def op(t, h):
                    take(idx, out=buf)
                    st = setter(handle, cvrs, n, ptr)
                    if st > 1:
                        check(st, call, t)
        else:
            sent = self.sent

            def op(t, h):  # discrete: only when its store changed since last sent
                now = store.tobytes()
                if sent.get(typ) == now:
                    return
                if take is not None:
                    take(idx, out=buf)
                st = setter(handle, cvrs, n, ptr)
                if st > 1:
                    check(st, call, t)
                sent[typ] = now
        op.spec = spec
        self.set_ops.append(op)

    def add_outputs(self, typ: str, vrs: list[int], store: np.ndarray, first: int) -> None:
        """Outputs of one type, written straight into ``store[first:first + len(vrs)]``: one Get call."""
        n = len(vrs)
        cvrs = (ctypes.c_uint * n)(*vrs)
        ptr = ctypes.cast(store.ctypes.data + first * store.itemsize, ctypes.POINTER(_C_TYPES[typ]))
        getter, handle, check = self._getters[typ], self.handle, self.check
        call = f"fmi2Get{typ}"

        def op(t, h):
            st = getter(handle, cvrs, n, ptr)
            if st > 1:
                check(st, call, t)

        op.spec = _spec(_OP_GET, getter, handle, call, check, (cvrs, store), elem=store.itemsize,
                        vrs=ctypes.addressof(cvrs), n=n, buf=ctypes.cast(ptr, ctypes.c_void_p).value)
        self.get_ops.append(op)

    def step_op(self) -> Callable:
        do_step, handle, check = self._do_step, self.handle, self.check

        def op(t, h):
            st = do_step(handle, t, h, 1)
            if st > 1:
                check(st, "fmi2DoStep", t)

        op.spec = _spec(_OP_STEP, do_step, handle, "fmi2DoStep", check)
        return op

    def set_inputs(self, t: float, h: float = 0.0) -> None:
        for op in self.set_ops:
            op(t, h)

    def get_outputs(self, t: float, h: float = 0.0) -> None:
        for op in self.get_ops:
            op(t, h)

    def forget_sent(self) -> None:
        """After the FMU state is set (its inputs too): send every discrete input again."""
        self.sent.clear()
        for valid in self._valid:
            valid[0] = 0

    # ------------------------------------------------------------------ setup, state, teardown
    def set_values(self, variables: dict, values: dict[str, Any], what: str) -> None:
        """Parameters (or start values) by name, one fmpy set call each."""
        slave = self.slave
        for name, value in values.items():
            var = variables[name]
            if var.type == "Real":
                fn, v = slave.setReal, float(value)
            elif var.type == "Integer":
                fn, v = slave.setInteger, int(value)
            elif var.type == "Boolean":
                fn, v = slave.setBoolean, bool(value)
            else:
                fn, v = slave.setString, str(value)
            self.call(f"setting {what} {name} = {value!r} failed", fn, [var.vr], [v])

    def lifecycle(self, method: str, t: float, **kwargs) -> None:
        """setupExperiment / enterInitializationMode / exitInitializationMode."""
        self.call(f"{method} failed at t = {t!r}", getattr(self.slave, method), **kwargs)

    def get_state(self, t: float):
        return self.call(f"fmi2GetFMUstate failed at t = {t!r}", self.slave.getFMUstate)

    def set_state(self, state) -> None:
        self.call("fmi2SetFMUstate failed", self.slave.setFMUstate, state)
        self.forget_sent()

    def free_state(self, state) -> None:
        self.call("fmi2FreeFMUstate failed", self.slave.freeFMUstate, state)

    def close(self) -> None:
        """Terminate and free the instance; errors are dropped (teardown must reach every block)."""
        for fn in (self.slave.terminate, self.slave.freeInstance):
            try:
                fn()
            except Exception:
                pass
