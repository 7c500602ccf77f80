"""Test-only FMU for the co-simulation master: an integrating block with an event.

x' = u + c*u2, u and u2 held over [t, t+h]; do_step(t, h) returns x(t+h). When x crosses
`threshold` upwards inside the step, the crossing instant t* = t + (threshold - x)/(u + c*u2) is
located exactly (a step ending within 1e-9 below the threshold counts as crossing), x jumps to threshold - jump at t*, impact_count += 1 and last_impact_time = t*.
No direct feedthrough: the model description declares dependencies="" for every output.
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


class MasterTestIntegrator(Fmi2Slave):
    description = "test integrator with threshold event (fobiped_fmu master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x0 = 0.0
        self.threshold = 1.0e9
        self.jump = 0.0
        self.c = 0.0
        self.u = 0.0
        self.u2 = 0.0
        self.x = 0.0
        self.impact_count = 0
        self.last_impact_time = -1.0
        for name in ("x0", "threshold", "jump", "c"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("u2", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output, initial=Fmi2Initial.exact))
        self.register_variable(Integer("impact_count", causality=Fmi2Causality.output,
                                       variability=Fmi2Variability.discrete, initial=Fmi2Initial.exact))
        self.register_variable(Real("last_impact_time", causality=Fmi2Causality.output,
                                    initial=Fmi2Initial.exact))

    def to_xml(self, model_options=dict()):
        return _declare(super().to_xml(model_options), {}, {"x": "m", "x0": "m", "u": "m/s"})

    def exit_initialization_mode(self):
        self.x = float(self.x0)

    def do_step(self, current_time, step_size):
        rate = self.u + self.c * self.u2
        x_new = self.x + step_size * rate
        tol = 1e-9  # a step that ends on the guard (event-sync sub-step to t*) takes the event
        if self.x < self.threshold - tol <= x_new and rate > 0.0:
            t_star = current_time + (self.threshold - self.x) / rate
            self.impact_count += 1
            self.last_impact_time = t_star
            x_new = self.threshold - self.jump + rate * (current_time + step_size - t_star)
        self.x = x_new
        return True
