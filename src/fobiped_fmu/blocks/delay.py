"""A pure delay of L samples: actuator (or sensor) latency as a block (docs/equations.md §8).

An integrating block in the sense of docs/architecture.md: ``step(t_k, h, u_k)`` stores u_k and
returns the output for t_(k+1), y(t_(k+1)) = u(t_(k+1-L)); before L samples have passed the output
is 0 (an empty actuator pipeline). Placed between ``fsmc.tau`` and ``plant.tau`` it makes the
plant apply, over [t_k, t_(k+1)), the torque the controller computed at t_(k-L) under any master
(one more sample under Jacobi, where the plant reads the FSMC's previous output). The scenario key
``[cosim] latency = L`` inserts it (L = 0: no block).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from fobiped_fmu.blocks.core import Port, check_step, check_vector, params_from, to_jsonable
from fobiped_fmu.blocks.core import CHANNELS, SIGNAL, Range, check_ranges
from fobiped_fmu.errors import ParameterError, StateError


@dataclass(frozen=True)
class DelayParams:
    """samples: the delay L in communication steps (int, 1..50); channels: width of the signal."""

    samples: int = 1
    channels: int = 2

    RANGES: ClassVar[dict[str, Range]] = {"samples": Range(1, 50, why="a delay (communication steps)"),
                                          "channels": CHANNELS}

    def __post_init__(self):
        for name, lo in (("samples", 1), ("channels", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= int(v) <= 50:
                raise ParameterError(f"{name} = {v!r} must be an integer in [{lo}, 50]")
        check_ranges(self)


class Delay:
    """y(t_(k+1)) = u(t_(k+1-L)) (integrating block: no direct feedthrough)."""

    def __init__(self, params: DelayParams | None = None, **overrides):
        self.params = params_from(DelayParams, params, overrides)
        self.m = int(self.params.channels)
        self.feedthrough: dict = {}
        self.reset()

    def input_ports(self) -> list[Port]:
        return [Port("u", self.m, "Real", "", "signal in (e.g. the controller's torque)", range=SIGNAL)]

    def output_ports(self) -> list[Port]:
        return [Port("y", self.m, "Real", "", "the signal L samples earlier (0 before)")]

    def reset(self) -> None:
        self._buf = [np.zeros(self.m) for _ in range(int(self.params.samples))]
        self.outputs = {"y": self._buf[0]}

    def step(self, t: float, h: float, inputs: dict) -> dict:
        check_step(t, h)
        self._buf.append(check_vector("u", inputs["u"], self.m).copy())
        del self._buf[0]
        self.outputs = {"y": self._buf[0]}
        return self.outputs

    def get_state(self) -> dict:
        return to_jsonable({"block": "delay", "buf": self._buf})

    def set_state(self, state: dict) -> None:
        if state.get("block") != "delay":
            raise StateError(f"state of block {state.get('block')!r} given to a delay")
        buf = [np.array(x, dtype=float) for x in state["buf"]]
        if len(buf) != int(self.params.samples) or any(b.shape != (self.m,) for b in buf):
            raise StateError(f"delay state has {len(buf)} samples, expected {self.params.samples} of {self.m}")
        self._buf = buf
        self.outputs = {"y": self._buf[0]}


__all__ = ["Delay", "DelayParams"]
