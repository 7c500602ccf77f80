"""The C kernel of one FMU, driven from Python with the Core protocol (for the number-for-number tests).

    core = NativeCore("Fopid2", alpha=0.7)       # kernels/fopid.c compiled (cached), via ctypes
    ref = python_core("Fopid2", alpha=0.7)       # the Python core the pythonfmu FMU would build
    core.step(t, h, inputs) == ref.step(t, h, inputs)

``NativeCore(model_identifier, **overrides)``: the kernel named after the FMU's core class (snake
case: HybridPlant -> ``hybrid_plant``) compiled with ``common/fob_common.c`` and its ``fob-deps``
(``{robot}`` = the FMU's robot) into a shared library in a cache folder keyed by a SHA-256 of the
sources, the headers, the compiler and the flags (``$FOBIPED_NATIVE_CACHE``, default the user
cache's ``fobiped_fmu/native``). Parameters are flattened from the pythonfmu FMU's own ParamSpec
list (defaults, overridden by ``overrides`` given as the core's fields, e.g. ``Kp=(40.0, 30.0)``,
``method="full"`` or its code) in FMI order: Real -> preal, Integer/Boolean/enumeration codes ->
pint, String -> pstr; ``params_flat`` holds what was passed. The robot pointer is
``&fob_robot_<robot>`` when the library exports that symbol, else NULL.

Protocol (as the Python cores): ``input_ports()``, ``output_ports()``, ``feedthrough``,
``outputs`` (numpy arrays for vector ports, float/int/bool scalars), ``step(t, h, inputs)``,
``reset()``, ``get_state() -> bytes``, ``set_state(bytes)``, and ``tune(**overrides)`` (the
kernel's tune with the full parameter vectors). Errors: FOB_ERROR at create or tune ->
ParameterError, FOB_DISCARD at step -> InputError, FOB_ERROR at step -> KernelError, a refused
state -> StateError; each with the kernel's message.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np

from fobiped_fmu.errors import FobipedError, InputError, ParameterError, StateError
from fobiped_fmu.native import toolchain
from fobiped_fmu.native.modeldesc import Interface, interface

FOB_OK, FOB_DISCARD, FOB_ERROR = 0, 1, 2
FOB_MSG_LEN = 512
HARNESS_FLAGS = toolchain.BASE_FLAGS + toolchain.WARN_FLAGS


class KernelError(FobipedError, RuntimeError):
    """A kernel step returned FOB_ERROR (a failure inside the block, not a bad input)."""


class _Msg(ctypes.Structure):
    _fields_ = [("text", ctypes.c_char * FOB_MSG_LEN)]


class _Dims(ctypes.Structure):
    _fields_ = [("robot", ctypes.c_void_p),
                ("n_preal", ctypes.c_int), ("n_pint", ctypes.c_int), ("n_pstr", ctypes.c_int),
                ("n_ureal", ctypes.c_int), ("n_uint", ctypes.c_int),
                ("n_yreal", ctypes.c_int), ("n_yint", ctypes.c_int)]


_PD, _PI, _PM = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int), ctypes.POINTER(_Msg)
_CREATE = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(_Dims), _PD, _PI,
                           ctypes.POINTER(ctypes.c_char_p), _PM)
_DESTROY = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
_TUNE = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, _PD, _PI, _PM)
_RESET = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, _PD, _PI, _PM)
_OUTPUTS = ctypes.CFUNCTYPE(None, ctypes.c_void_p, _PD, _PI)
_SIZE = ctypes.CFUNCTYPE(ctypes.c_size_t, ctypes.c_void_p)
_SAVE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)
_RESTORE = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, _PM)


class _Kernel(ctypes.Structure):
    _fields_ = [("block", ctypes.c_char_p), ("sampled", ctypes.c_int),
                ("create", _CREATE), ("destroy", _DESTROY), ("tune", _TUNE), ("reset", _RESET),
                ("step", _STEP), ("outputs", _OUTPUTS),
                ("state_size", _SIZE), ("save", _SAVE), ("restore", _RESTORE)]


# -- compiling (cached) --------------------------------------------------------------------------
def cache_dir() -> Path:
    env = os.environ.get("FOBIPED_NATIVE_CACHE")
    if env:
        return Path(env)
    from fobiped_fmu.resources import user_cache_dir
    return user_cache_dir().parent / "native"


_LIBS: dict[str, ctypes.CDLL] = {}
_LOCK = threading.Lock()


def library_path(kernel: str, robot: str, flags=HARNESS_FLAGS) -> Path:
    """The cached shared library of ``kernel`` for ``robot`` (compiled when missing)."""
    cc = toolchain.find_compiler()
    sources = toolchain.kernel_sources(kernel, robot)
    h = hashlib.sha256()
    h.update(("\0".join([cc, *flags, *toolchain.LIBS]) + "\0").encode())
    for p in sources + toolchain.headers():
        h.update(p.relative_to(toolchain.C_DIR).as_posix().encode() + b"\0")
        h.update(p.read_bytes())
    out = cache_dir() / f"{kernel}-{robot}-{h.hexdigest()[:20]}.so"
    if not out.is_file():
        toolchain.compile_shared(sources, out, flags, cc=cc)
    return out


def load_library(kernel: str, robot: str) -> ctypes.CDLL:
    path = str(library_path(kernel, robot))
    with _LOCK:
        lib = _LIBS.get(path)
        if lib is None:
            lib = _LIBS[path] = ctypes.CDLL(path)
        return lib


def robot_pointer(lib: ctypes.CDLL, robot: str) -> int | None:
    """Address of ``fob_robot_<robot>`` in ``lib``, None when it does not export it."""
    try:
        return ctypes.addressof(ctypes.c_ubyte.in_dll(lib, f"fob_robot_{robot}"))
    except ValueError:
        return None


# -- parameters ----------------------------------------------------------------------------------
def flatten_spec(spec, value) -> list:
    """The FMI scalars of one ParamSpec holding ``value`` (a field value as the core takes it)."""
    if spec.enum:
        if isinstance(value, str):
            if value not in spec.enum:
                raise ParameterError(f"{spec.name} = {value!r} is not one of {spec.enum}")
            return [spec.enum.index(value)]
        return [int(value)]
    if spec.shape == ():
        if spec.kind == "Real":
            return [float(value)]
        if spec.kind == "String":
            return [str(value)]
        return [int(bool(value))] if spec.kind == "Boolean" else [int(value)]
    arr = np.asarray(value)
    n = int(np.prod(spec.shape))
    if arr.size != n:
        raise ParameterError(f"{spec.name}: {arr.size} values given, the FMU has {n} ({spec.shape})")
    if spec.kind == "Real":
        return [float(v) for v in arr.ravel().tolist()]
    return [int(v) for v in arr.ravel().tolist()]


def flatten_parameters(itf: Interface, overrides: dict) -> tuple[list[float], list[int], list[str]]:
    """(preal, pint, pstr) of the FMU's parameters with ``overrides`` ({field or FMI name: value})."""
    known = {s.arg for s in itf.specs} | {s.name for s in itf.specs}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ParameterError(f"{itf.model}: {unknown} are not parameters of the FMU "
                             f"(parameters: {[s.arg for s in itf.specs]})")
    preal: list[float] = []
    pint: list[int] = []
    pstr: list[str] = []
    for s in itf.specs:
        value = overrides.get(s.arg, overrides.get(s.name, s.default))
        flat = flatten_spec(s, value) if (s.arg in overrides or s.name in overrides) else s.flat_default()
        if s.kind == "Real":
            preal.extend(float(v) for v in flat)
        elif s.kind == "String":
            pstr.extend(str(v) for v in flat)
        else:
            pint.extend(int(v) for v in flat)
    return preal, pint, pstr


def python_core(model_identifier: str, **overrides):
    """The Python core of FMU ``model_identifier`` with ``overrides`` (its factory's build: what the
    pythonfmu FMU builds for those parameter values). Enumeration codes are turned into strings."""
    itf = interface(model_identifier)
    by_name = {s.name: s for s in itf.specs}
    fixed = {}
    for k, v in overrides.items():
        s = by_name.get(k)
        if s is not None and s.arg != k:
            k = s.arg
        s = next((x for x in itf.specs if x.arg == k), None)
        if s is not None and s.enum and not isinstance(v, str):
            v = s.enum[int(v)]
        fixed[k] = v
    return itf.factory.build(fixed)


# -- the core ------------------------------------------------------------------------------------
def _msg_text(msg: _Msg) -> str:
    return msg.text.decode("utf-8", "replace")


class NativeCore:
    """The C kernel of FMU ``model_identifier`` with the Python Core protocol (module docstring)."""

    def __init__(self, model_identifier: str, **overrides):
        self.model = model_identifier
        self.interface = itf = interface(model_identifier)
        self.kernel_name = itf.kernel
        self._lib = load_library(itf.kernel, itf.robot)
        try:
            self._k = _Kernel.in_dll(self._lib, f"fob_kernel_{itf.kernel}")
        except ValueError:
            raise toolchain.NativeBuildError(f"kernels/{itf.kernel}.c does not export fob_kernel_{itf.kernel}") from None
        self.block = self._k.block.decode()
        self.sampled = bool(self._k.sampled)
        self.feedthrough = dict(itf.feedthrough)
        self._inputs = list(itf.inputs)
        self._outputs = list(itf.outputs)
        self.robot_pointer = robot_pointer(self._lib, itf.robot)
        c = itf.counts
        self.dims = _Dims(self.robot_pointer, c["preal"], c["pint"], c["pstr"], c["ureal"], c["uint"],
                          c["yreal"], c["yint"])
        self._u_real = (ctypes.c_double * max(c["ureal"], 1))()
        self._u_int = (ctypes.c_int * max(c["uint"], 1))()
        self._y_real = (ctypes.c_double * max(c["yreal"], 1))()
        self._y_int = (ctypes.c_int * max(c["yint"], 1))()
        self._msg = _Msg()
        self._self = ctypes.c_void_p()
        self.overrides = dict(overrides)
        preal, pint, pstr = flatten_parameters(itf, overrides)
        self.params_flat = {"preal": preal, "pint": pint, "pstr": pstr}
        self._pbufs = self._param_buffers(preal, pint, pstr)
        st = self._k.create(ctypes.byref(self._self), ctypes.byref(self.dims), self._pbufs[0], self._pbufs[1],
                            self._pbufs[2], ctypes.byref(self._msg))
        if st != FOB_OK or not self._self.value:
            self._self = ctypes.c_void_p()
            raise ParameterError(_msg_text(self._msg) or f"{self.model}: create failed (status {st})")
        self._plan_in = self._plan(self._inputs, "u")
        self._plan_out = self._plan(self._outputs, "y")
        self._read_outputs()

    @staticmethod
    def _param_buffers(preal, pint, pstr):
        r = (ctypes.c_double * max(len(preal), 1))(*preal)
        i = (ctypes.c_int * max(len(pint), 1))(*pint)
        s = (ctypes.c_char_p * max(len(pstr), 1))(*[x.encode() for x in pstr])
        return r, i, s

    @staticmethod
    def _plan(ports, _what):
        """per port: (name, size, kind, store 'real'|'int', offset)"""
        plan, nr, ni = [], 0, 0
        for p in ports:
            n = max(p.size, 1)
            if p.kind == "Real":
                plan.append((p.name, p.size, p.kind, "real", nr))
                nr += n
            else:
                plan.append((p.name, p.size, p.kind, "int", ni))
                ni += n
        return plan

    # -- protocol --
    def input_ports(self):
        return list(self._inputs)

    def output_ports(self):
        return list(self._outputs)

    def _write_inputs(self, inputs):
        inputs = inputs or {}
        for name, size, kind, store, off in self._plan_in:
            if name not in inputs:
                raise InputError(f"{self.model}: input {name!r} missing")
            val = inputs[name]
            if size == 0:
                vals = [np.asarray(val).reshape(()).item() if np.ndim(val) else val]
            else:
                arr = np.asarray(val).ravel()
                if arr.size != size:
                    raise InputError(f"{name}: expected {size} values, got shape {np.shape(val)} ({val!r})")
                vals = arr.tolist()
            if store == "real":
                buf = self._u_real
                for j, x in enumerate(vals):
                    buf[off + j] = float(x)
            else:
                buf = self._u_int
                for j, x in enumerate(vals):
                    buf[off + j] = int(x)

    def _read_outputs(self) -> dict:
        self._k.outputs(self._self, self._y_real, self._y_int)
        out = {}
        for name, size, kind, store, off in self._plan_out:
            buf = self._y_real if store == "real" else self._y_int
            n = max(size, 1)
            vals = buf[off:off + n]
            if kind == "Boolean":
                vals = [bool(v) for v in vals]
            if size == 0:
                out[name] = vals[0]
            else:
                dtype = {"Real": np.float64, "Integer": np.int64, "Boolean": np.bool_}[kind]
                out[name] = np.array(vals, dtype=dtype)
        self.outputs = out
        return out

    def step(self, t: float, h: float, inputs: dict | None = None) -> dict:
        self._write_inputs(inputs)
        st = self._k.step(self._self, float(t), float(h), self._u_real, self._u_int, ctypes.byref(self._msg))
        if st == FOB_DISCARD:
            raise InputError(_msg_text(self._msg))
        if st != FOB_OK:
            raise KernelError(_msg_text(self._msg) or f"{self.model}: step failed (status {st})")
        return self._read_outputs()

    def reset(self) -> None:
        self._k.reset(self._self)
        self._read_outputs()

    def tune(self, **overrides) -> None:
        """The kernel's tune with the parameters ``{**self.overrides, **overrides}``."""
        new = {**self.overrides, **overrides}
        preal, pint, pstr = flatten_parameters(self.interface, new)
        bufs = self._param_buffers(preal, pint, pstr)
        st = self._k.tune(self._self, bufs[0], bufs[1], ctypes.byref(self._msg))
        if st != FOB_OK:
            raise ParameterError(_msg_text(self._msg) or f"{self.model}: tune failed (status {st})")
        self.overrides, self._pbufs = new, bufs
        self.params_flat = {"preal": preal, "pint": pint, "pstr": pstr}

    def state_size(self) -> int:
        return int(self._k.state_size(self._self))

    def get_state(self) -> bytes:
        n = self.state_size()
        buf = (ctypes.c_ubyte * max(n, 1))()
        self._k.save(self._self, buf)
        return bytes(buf)[:n]

    def set_state(self, state: bytes) -> None:
        data = bytes(state)
        buf = (ctypes.c_ubyte * max(len(data), 1)).from_buffer_copy(data + b"\0" * (len(data) == 0))
        st = self._k.restore(self._self, buf, len(data), ctypes.byref(self._msg))
        if st != FOB_OK:
            raise StateError(_msg_text(self._msg) or f"{self.model}: state refused (status {st})")
        self._read_outputs()

    def close(self) -> None:
        if getattr(self, "_self", None) is not None and self._self.value:
            self._k.destroy(self._self)
            self._self = ctypes.c_void_p()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001  (interpreter shutdown)
            pass

    def __repr__(self):
        return f"NativeCore({self.model!r}, kernel={self.kernel_name!r}, {self.overrides})"


__all__ = ["NativeCore", "python_core", "KernelError", "flatten_parameters", "library_path", "load_library",
           "cache_dir", "FOB_OK", "FOB_DISCARD", "FOB_ERROR"]
