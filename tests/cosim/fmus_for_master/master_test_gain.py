"""Test-only FMU for the co-simulation master: a sampled block with direct feedthrough.

do_step(t, h) samples the inputs at t, acc += x, u = -k*x - k2*x2 - ki*acc, holds u over [t, t+h).
u depends directly on x and x2 (declared in ModelStructure); the input impact_count is only
counted (n_impacts_seen output = impact_count sampled at t, also direct). acc is internal memory
outside the registered variables, saved in the FMU state.
"""
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
import ctypes

# pythonfmu 0.7.0's binary steals one reference to this module's globals at every
# instantiation (see fobiped_fmu.fmi.base.pin_script_globals); give it back.
ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))


def _declare(root, deps, units):
    """Post-process pythonfmu's modelDescription: output dependencies and units."""
    from xml.etree.ElementTree import Element, SubElement

    defs = Element("UnitDefinitions")
    for unit in sorted(set(units.values())):
        SubElement(defs, "Unit", attrib={"name": unit})
    position = list(root).index(root.find("CoSimulation")) + 1
    root.insert(position, defs)
    index = {}
    for i, sv in enumerate(root.find("ModelVariables")):
        index[sv.get("name")] = i + 1
        unit = units.get(sv.get("name"))
        if unit:
            sv[0].set("unit", unit)
    for unk in root.find("ModelStructure").find("Outputs"):
        name = [n for n, i in index.items() if i == int(unk.get("index"))][0]
        unk.set("dependencies", " ".join(str(index[d]) for d in deps.get(name, ())))
    return root


class MasterTestGain(Fmi2Slave):
    description = "test sampled gain with memory (fobiped_fmu master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k = 1.0
        self.k2 = 0.0
        self.ki = 0.0
        self.x = 0.0
        self.x2 = 0.0
        self.impact_count = 0
        self.u = 0.0
        self.n_impacts_seen = 0
        self.acc = 0.0
        for name in ("k", "k2", "ki"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        self.register_variable(Real("x", causality=Fmi2Causality.input))
        self.register_variable(Real("x2", causality=Fmi2Causality.input))
        self.register_variable(Integer("impact_count", causality=Fmi2Causality.input,
                                       variability=Fmi2Variability.discrete))
        self.register_variable(Real("u", causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
        self.register_variable(Integer("n_impacts_seen", causality=Fmi2Causality.output,
                                       variability=Fmi2Variability.discrete, initial=Fmi2Initial.exact))

    def to_xml(self, model_options=dict()):
        return _declare(super().to_xml(model_options),
                        {"u": ("x", "x2"), "n_impacts_seen": ("impact_count",)},
                        {"x": "m", "u": "m/s"})

    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state["acc"] = self.acc
        return state

    def do_step(self, current_time, step_size):
        self.acc += self.x
        self.u = -self.k * self.x - self.k2 * self.x2 - self.ki * self.acc
        self.n_impacts_seen = self.impact_count
        return True
