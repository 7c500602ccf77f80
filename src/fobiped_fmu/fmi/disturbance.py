"""The disturbance source on the FMI side: the FMU scripts' factory (Disturbance2, Disturbance5) and
the FMI parameter values that make a source reproduce a scenario's disturbances (used by ``ssp``).

The core, ``fobiped_fmu.blocks.disturbance.DisturbanceSource``, knows nothing of FMI; what is FMI here: the
parameter names (``amplitude[j,k]`` ...), ``kind[j,k]`` exposed as Integer parameters, and an
infinite t_end written as the largest double (:data:`T_END_INF`, 1.8e308 s), because FMI/SSP hosts
parse "inf" inconsistently.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.blocks.disturbance import KIND_CODES, MAX_TERMS, DisturbanceSource

T_END_INF = float(np.finfo(float).max)  # stands for t_end = inf in FMI/SSP files


def disturbance_parameters(disturbances, joints: int, terms: int = MAX_TERMS, t0: float = 0.0,
                           grid_step: float = 0.0) -> dict[str, Any]:
    """FMI parameter values ({"amplitude[1,1]": 25.0, ..., "t0": t0, "grid_step": h}) of a source that reproduces
    the scenario's ``disturbances`` (signals.Disturbance, file order kept per joint).

    ScenarioError when a joint has more than ``terms`` terms or a joint is out of range.
    Infinite t_end is written as :data:`T_END_INF`. Unused terms are left at their defaults.
    """
    per_joint: dict[int, list] = {j: [] for j in range(1, joints + 1)}
    for d in disturbances:
        if d.joint not in per_joint:
            raise ScenarioError(f"disturbance on joint {d.joint}: the plant has joints 1..{joints}")
        per_joint[d.joint].append(d)
    out: dict[str, Any] = {}
    for j, ds in per_joint.items():
        if len(ds) > terms:
            raise ScenarioError(f"joint {j} has {len(ds)} disturbance terms; the source FMU holds at most {terms}")
        for k, d in enumerate(ds, start=1):
            if d.kind not in KIND_CODES:
                raise ScenarioError(f"disturbance kind {d.kind!r} is not one of {tuple(KIND_CODES)}")
            out[f"amplitude[{j},{k}]"] = float(d.amplitude)
            out[f"omega[{j},{k}]"] = float(d.omega)
            out[f"kind[{j},{k}]"] = KIND_CODES[d.kind]
            out[f"t_start[{j},{k}]"] = float(d.t_start)
            out[f"t_end[{j},{k}]"] = T_END_INF if d.t_end == math.inf else float(d.t_end)
    out["t0"] = float(t0)
    out["grid_step"] = float(grid_step)
    return out


def fmu_factory(joints: int, terms: int = MAX_TERMS):
    """The FMU scripts' factory (imports the FMI layer, hence pythonfmu, only when called): the
    source with fixed ``joints``/``terms``, and ``kind[j,k]`` exposed as Integer parameters."""
    from fobiped_fmu.fmi.factories import CoreFactory   # imports pythonfmu: only when an FMU script asks

    class DisturbanceFactory(CoreFactory):
        def parameters(self, core):
            return [dataclasses.replace(s, kind="Integer") if s.name == "kind" else s
                    for s in super().parameters(core)]

        def build(self, overrides):
            if "kind" in overrides:  # FMI Integer matrix -> ints
                overrides = {**overrides, "kind": tuple(tuple(int(v) for v in row) for row in overrides["kind"])}
            return super().build(overrides)

    return DisturbanceFactory(DisturbanceSource, joints=joints, terms=terms)


__all__ = ["disturbance_parameters", "fmu_factory", "T_END_INF"]
