"""Drive an FMI 3.0 Model Exchange plant (fobiped_fmu.fmi.fmi3) inside the master's closed loop.

    system = MeSystem(components, connections, inputs, me=("plant",))   # a cosim.System
    with Master(system, step=1e-3) as master: ...                      # the ME plant is integrated here

:class:`MeDriver` makes a Model Exchange FMU look like the FMI 2.0 co-simulation slave the master
expects (fmpy's FMU2Slave methods and the ctypes-style ``dll.fmi2DoStep/SetReal/GetReal/...``
calls of its hot loop), so the master's algorithms (Jacobi, Gauss-Seidel, event-sync with
rollback) run unchanged. ``doStep(t, h)`` is an integrating block's step (docs/architecture.md):
the inputs set before it are held over [t, t+h] and the outputs are those at t+h. Inside it:

1. scipy's ``solve_ivp`` (DOP853, rtol = 1e-10, atol = 1e-12 by default) integrates
   dx/dt = fmi3GetContinuousStateDerivatives from the FMU's states, with one terminal event per
   event indicator (fmi3GetEventIndicators; any sign change, located by solve_ivp's root finder
   on its dense output to machine precision);
2. at an event: fmi3SetTime(t*), the located state, fmi3EnterEventMode, fmi3UpdateDiscreteStates
   until no further update is needed (the plant applies its impact map when its impact test
   holds), fmi3EnterContinuousTimeMode, and integration restarts from the FMU's (post-impact)
   state. After an event that left the state unchanged (the indicator is ~0 there), the first
   ``nudge`` = 1e-9 s is integrated without events so the same root is not found again.
3. terminateSimulation (the plant fell) ends the integration: the FMU holds its state.

The plant's impact_count / last_impact_time outputs change as with the co-simulation plant, so
event-sync mode splits the macro step at last_impact_time exactly as it does for the CS plant.

:class:`MeSystem` is a cosim.System whose components listed in ``me`` are such FMUs: their model
description is read with the FMI 3.0 types mapped to the master's (Float64 -> Real, Int32 ->
Integer), a co-simulation view of the driver's capabilities (``coSimulation``: variable step,
FMU state) and no direct feedthrough (an integrating block). ``make_slave`` is the master's hook.
"""

from __future__ import annotations

import ctypes
import os
from types import SimpleNamespace
from typing import Any

import numpy as np

from fobiped_fmu.cosim.system import FmuInfo, System, VarInfo

#: FMI 3.0 type -> the master's FMI 2.0 type names
TYPE_MAP = {"Float64": "Real", "Float32": "Real", "Int32": "Integer", "Boolean": "Boolean", "String": "String"}
OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4


class _Description:
    """An FMI 3.0 model description seen as a co-simulation component (attributes delegated)."""

    def __init__(self, md):
        self._md = md
        me = md.modelExchange
        self.coSimulation = SimpleNamespace(
            modelIdentifier=me.modelIdentifier, canGetAndSetFMUstate=bool(me.canGetAndSetFMUstate),
            canSerializeFMUstate=bool(me.canSerializeFMUstate), canHandleVariableCommunicationStepSize=True,
            canBeInstantiatedOnlyOncePerProcess=bool(me.canBeInstantiatedOnlyOncePerProcess))

    def __getattr__(self, name):
        return getattr(self._md, name)


def read_me_info(path) -> FmuInfo:
    """FmuInfo of an FMI 3.0 Model Exchange FMU for the master (types mapped, no feedthrough)."""
    from fmpy import read_model_description

    md = read_model_description(str(path), validate=False)
    if md.modelExchange is None or not md.fmiVersion.startswith("3."):
        raise ValueError(f"{os.fspath(path)!r} is not an FMI 3.0 Model Exchange FMU")
    variables = {}
    for v in md.modelVariables:
        if v.causality == "independent" or v.type not in TYPE_MAP:
            continue
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None and getattr(v.declaredType, "unit", None) else "")
        variables[v.name] = VarInfo(v.name, v.valueReference, TYPE_MAP[v.type], v.causality or "local",
                                    v.variability or "continuous", unit or "", v.start)
    deps = {name: () for name, v in variables.items() if v.causality == "output"}
    return FmuInfo(str(path), _Description(md), variables, deps)


class MeDriver:
    """An FMI 3.0 Model Exchange FMU behind fmpy's FMU2Slave interface; see the module docstring.

    MeDriver(guid, unzipDirectory, modelIdentifier, instanceName, log=None, rtol=1e-10, atol=1e-12,
             method="DOP853", nudge=1e-9)

    log: a deque receiving ``(instance, status, category, message)`` like the master's log.
    ``event_log``: (time, impact applied) for every event handled.
    """

    def __init__(self, guid: str, unzipDirectory: str, modelIdentifier: str, instanceName: str,
                 log=None, rtol: float = 1e-10, atol: float = 1e-12, method: str = "DOP853",
                 nudge: float = 1e-9):
        from fmpy.fmi3 import FMU3Model

        self.instanceName = instanceName
        self._fmu = FMU3Model(guid=guid, unzipDirectory=unzipDirectory, modelIdentifier=modelIdentifier,
                              instanceName=instanceName)
        self._log = log
        self.rtol, self.atol, self.method, self.nudge = float(rtol), float(atol), method, float(nudge)
        self.terminated = False  # the FMU asked to terminate (fallen)
        self.event_log: list[tuple[float, bool]] = []
        self.n_rhs = 0
        self.component = self  # the "handle" the master passes back to the dll calls
        self.dll = SimpleNamespace(fmi2DoStep=self._do_step, fmi2SetReal=self._set_real,
                                   fmi2SetInteger=self._set_integer, fmi2SetBoolean=self._set_boolean,
                                   fmi2GetReal=self._get_real, fmi2GetInteger=self._get_integer,
                                   fmi2GetBoolean=self._get_boolean)

    # ------------------------------------------------------------------ logging
    def _logger(self, env, status, category, message):
        if self._log is not None:
            self._log.append((self.instanceName, int(status),
                              category.decode(errors="replace") if category else "",
                              message.decode(errors="replace") if message else ""))

    def _note(self, status: int, message: str):
        if self._log is not None:
            self._log.append((self.instanceName, status, "cosim.me", message))

    # ------------------------------------------------------------------ FMU2Slave-like life cycle
    def instantiate(self, callbacks=None, loggingOn=False, visible=False):
        f = self._fmu
        f.instantiate(visible=visible, loggingOn=loggingOn, logMessage=self._logger)
        self._c = f.component
        self._nx = f.getNumberOfContinuousStates()
        self._nz = f.getNumberOfEventIndicators()
        self._x = np.zeros(self._nx)
        self._dx = np.zeros(self._nx)
        self._z = np.zeros(max(self._nz, 1))
        dbl = ctypes.POINTER(ctypes.c_double)
        self._px, self._pdx, self._pz = (a.ctypes.data_as(dbl) for a in (self._x, self._dx, self._z))
        self._start_time = 0.0

    def setupExperiment(self, tolerance=None, startTime=0.0, stopTime=None):
        self._start_time = float(startTime)

    def enterInitializationMode(self):
        self._fmu.enterInitializationMode(startTime=self._start_time)

    def exitInitializationMode(self):
        f = self._fmu
        f.exitInitializationMode()
        self._update_discrete(self._start_time, initial=True)
        f.enterContinuousTimeMode()
        self._time = self._start_time

    def setReal(self, vr, values):
        self._fmu.setFloat64(list(vr), [float(v) for v in values])

    def setInteger(self, vr, values):
        self._fmu.setInt32(list(vr), [int(v) for v in values])

    def setBoolean(self, vr, values):
        self._fmu.setBoolean(list(vr), [bool(v) for v in values])

    def setString(self, vr, values):
        self._fmu.setString(list(vr), [str(v) for v in values])

    def getReal(self, vr):
        return self._fmu.getFloat64(list(vr))

    def getFMUstate(self):
        return (self._fmu.getFMUState(), self._time, self.terminated, len(self.event_log))

    def setFMUstate(self, state):
        fmu_state, self._time, self.terminated, n_events = state
        self._fmu.setFMUState(fmu_state)
        del self.event_log[n_events:]

    def freeFMUstate(self, state):
        self._fmu.freeFMUState(state[0])

    def terminate(self):
        self._fmu.terminate()

    def freeInstance(self):
        self._fmu.freeInstance()

    def freeLibrary(self):
        self._fmu.freeLibrary()

    # ------------------------------------------------------------------ dll-style calls (hot loop)
    def _call(self, what: str, fn, *args) -> int:
        try:
            fn(*args)
            return OK
        except Exception as exc:
            self._note(ERROR, f"{what}: {exc}")
            return ERROR

    def _set_real(self, handle, vrs, n, ptr):
        return self._call("fmi3SetFloat64", self._fmu.fmi3SetFloat64, self._c, vrs, n, ptr, n)

    def _get_real(self, handle, vrs, n, ptr):
        return self._call("fmi3GetFloat64", self._fmu.fmi3GetFloat64, self._c, vrs, n, ptr, n)

    def _set_integer(self, handle, vrs, n, ptr):
        return self._call("fmi3SetInt32", self._fmu.fmi3SetInt32, self._c, vrs, n, ptr, n)

    def _get_integer(self, handle, vrs, n, ptr):
        return self._call("fmi3GetInt32", self._fmu.fmi3GetInt32, self._c, vrs, n, ptr, n)

    def _set_boolean(self, handle, vrs, n, ptr):  # the master's Booleans are C ints, FMI 3.0's are bytes
        vals = (ctypes.c_bool * n)(*[bool(ptr[i]) for i in range(n)])
        return self._call("fmi3SetBoolean", self._fmu.fmi3SetBoolean, self._c, vrs, n, vals, n)

    def _get_boolean(self, handle, vrs, n, ptr):
        vals = (ctypes.c_bool * n)()
        st = self._call("fmi3GetBoolean", self._fmu.fmi3GetBoolean, self._c, vrs, n, vals, n)
        for i in range(n):
            ptr[i] = int(vals[i])
        return st

    def _do_step(self, handle, t, h, no_set_prior=1) -> int:
        try:
            self.integrate(float(t), float(t) + float(h))
            return OK
        except Exception as exc:
            self._note(ERROR, f"doStep(t = {t!r}, h = {h!r}): {type(exc).__name__}: {exc}")
            return ERROR

    # ------------------------------------------------------------------ integration
    def _set_x(self, t: float, x) -> None:
        f, c = self._fmu, self._c
        f.fmi3SetTime(c, t)
        self._x[:] = x
        f.fmi3SetContinuousStates(c, self._px, self._nx)

    def _rhs(self, t, x):
        self.n_rhs += 1
        self._set_x(t, x)
        self._fmu.fmi3GetContinuousStateDerivatives(self._c, self._pdx, self._nx)
        return self._dx.copy()

    def _indicator(self, i: int):
        def g(t, x):
            self._set_x(t, x)
            self._fmu.fmi3GetEventIndicators(self._c, self._pz, self._nz)
            return float(self._z[i])

        g.terminal = True
        g.direction = 0
        return g

    def _update_discrete(self, t: float, initial: bool = False) -> bool:
        """Event mode at t: update until converged; True when the FMU changed its states."""
        f = self._fmu
        if not initial:
            f.enterEventMode()
        changed = False
        for _ in range(100):
            need, terminate, _, values_changed, _, _ = f.updateDiscreteStates()
            changed = changed or bool(values_changed)
            if terminate:
                self.terminated = True
                self._note(WARNING, f"the FMU asked to terminate at t = {t!r}; it holds its state from here")
                break
            if not need:
                break
        if not initial:
            f.enterContinuousTimeMode()
            self.event_log.append((t, changed))
        return changed

    def integrate(self, t_a: float, t_b: float) -> None:
        """Integrate from t_a to t_b with the current inputs held, handling every state event."""
        from scipy.integrate import solve_ivp

        f, c = self._fmu, self._c
        if self.terminated or t_b <= t_a:
            f.fmi3SetTime(c, t_b)
            return
        f.fmi3GetContinuousStates(c, self._px, self._nx)
        x = self._x.copy()
        t = t_a
        events = [self._indicator(i) for i in range(self._nz)]
        quiet_until = -np.inf
        for _ in range(10000):
            if t >= t_b:
                break
            if quiet_until > t:  # after an event that left the state: step off the root first
                t1 = min(quiet_until, t_b)
                sol = solve_ivp(self._rhs, (t, t1), x, method=self.method, rtol=self.rtol, atol=self.atol)
                x, t = sol.y[:, -1].copy(), t1
                continue
            sol = solve_ivp(self._rhs, (t, t_b), x, method=self.method, rtol=self.rtol, atol=self.atol,
                            events=events or None)
            if sol.status == -1:
                raise RuntimeError(f"solve_ivp failed at t = {sol.t[-1]!r}: {sol.message}")
            hit = [i for i, te in enumerate(sol.t_events or []) if len(te)] if events else []
            if not hit:
                x, t = sol.y[:, -1].copy(), t_b
                break
            i = min(hit, key=lambda k: sol.t_events[k][0])
            t_ev, x_ev = float(sol.t_events[i][0]), sol.y_events[i][0]
            self._set_x(t_ev, x_ev)
            changed = self._update_discrete(t_ev)
            f.fmi3GetContinuousStates(c, self._px, self._nx)
            x, t = self._x.copy(), t_ev
            if self.terminated:
                break
            if not changed:
                quiet_until = t_ev + self.nudge
        else:
            raise RuntimeError(f"more than 10000 events in [{t_a!r}, {t_b!r}]")
        self._set_x(t_b if not self.terminated else t, x)
        if self.terminated:
            f.fmi3SetTime(c, t_b)


class MeSystem(System):
    """A cosim.System whose components named in ``me`` are FMI 3.0 Model Exchange FMUs (MeDriver).

    MeSystem(components, connections, inputs, me=("plant",), driver_options={"rtol": 1e-10})
    """

    def __init__(self, components=(), connections=(), inputs=(), me: tuple[str, ...] = (),
                 driver_options: dict[str, Any] | None = None):
        super().__init__(list(components), list(connections), list(inputs))
        self.me = tuple(me)
        self.driver_options = dict(driver_options or {})
        self.drivers: dict[str, MeDriver] = {}

    def info(self, name: str) -> FmuInfo:
        if name not in self.me:
            return super().info(name)
        comp = self.component(name)
        key = "me:" + os.fspath(comp.fmu)
        if key not in self._infos:
            self._infos[key] = read_me_info(comp.fmu)
        return self._infos[key]

    def make_slave(self, name: str, md, unzip_dir: str, log):
        """The master's hook: a MeDriver for an ME component, None for the others."""
        if name not in self.me:
            return None
        drv = MeDriver(guid=md.guid, unzipDirectory=unzip_dir, modelIdentifier=md.coSimulation.modelIdentifier,
                       instanceName=name, log=log, **self.driver_options)
        self.drivers[name] = drv
        return drv


__all__ = ["MeDriver", "MeSystem", "read_me_info", "TYPE_MAP"]
