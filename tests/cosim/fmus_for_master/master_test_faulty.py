"""Test-only FMU for the co-simulation master: refuses a step when its input exceeds a limit.

Input w has no start value (stripped from the model description) to exercise validation.
do_step logs an error and returns False (fmi2Discard) when w > limit; y = w otherwise (no
direct feedthrough declared: y is the value sampled at the previous step).
"""
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status
import ctypes

# pythonfmu 0.7.0's binary steals one reference to this module's globals at every
# instantiation (see fobiped_fmu.fmi.base.pin_script_globals); give it back.
ctypes.pythonapi.Py_IncRef(ctypes.py_object(globals()))


class MasterTestFaulty(Fmi2Slave):
    description = "test block that fails on purpose (fobiped_fmu master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.limit = 1.0
        self.w = 0.0
        self.y = 0.0
        self.register_variable(Real("limit", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("w", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output, initial=Fmi2Initial.exact))

    def to_xml(self, model_options=dict()):
        root = super().to_xml(model_options)
        for sv in root.find("ModelVariables"):
            if sv.get("name") == "w":
                sv[0].attrib.pop("start", None)
        for unk in root.find("ModelStructure").find("Outputs"):
            unk.set("dependencies", "")
        return root

    def do_step(self, current_time, step_size):
        if self.w > self.limit:
            self.log(f"w = {self.w} exceeds limit = {self.limit} at t = {current_time}",
                     status=Fmi2Status.error)
            return False
        self.y = self.w
        return True
