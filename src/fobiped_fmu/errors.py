"""Error types of fobiped_fmu: one per failure family, each raised with the offending name and value.

Every error class of the package is defined here; the modules that raise one also import it
(``fobiped_fmu.cosim.adapter.FmuStepError``, ``fobiped_fmu.fmi.build.BuildError``, ...), so the
names they exported stay importable from there.
"""

import signal


class FobipedError(Exception):
    """Base of every error raised by fobiped_fmu."""


class ParameterError(FobipedError, ValueError):
    """A parameter is out of range, of the wrong type or of the wrong dimension.

    The message names the parameter and the bad value, e.g. ``alpha = 1.5 is outside (0, 1)``.
    """


class InputError(FobipedError, ValueError):
    """A signal fed to a block at run time is non-finite or has the wrong shape."""


class StateError(FobipedError, ValueError):
    """A saved state given to ``set_state`` does not fit the block."""


class ScenarioError(FobipedError, ValueError):
    """A scenario file or dict is malformed: unknown key, wrong type, value out of range."""


class StudyError(ScenarioError):
    """A study file or dict is malformed (``fobiped_fmu.app.study``): names the key and the bad value."""


class SystemError_(FobipedError, ValueError):
    """A co-simulation system (components + connections) is inconsistent."""


class AccessError(ParameterError):
    """An FMU get/set call names an unknown value reference, a variable of another type or an output.

    Raised by the FMI wrapper (``fobiped_fmu.fmi.base.CoreSlave``); nothing is changed by the call.
    """


class FmuStepError(FobipedError, RuntimeError):
    """An FMU answered a call (doStep, set/get, state handling) with fmi2Discard/Error/Fatal.

    Raised by the master's one error choke point (``fobiped_fmu.cosim.adapter.Block``); the message
    names the component, the call, the time and the FMU's last log messages.
    """


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM from the command line) during a run, raised between communication steps.

    ``t`` is the time reached (s): every step up to t is complete. ``signum`` is the signal that
    interrupted the run. A KeyboardInterrupt, so code that does not know it still stops.
    """

    def __init__(self, t: float, signum: int = signal.SIGINT):
        super().__init__(f"interrupted at t = {t:.6g} s")
        self.t = float(t)
        self.signum = signum


class BuildError(FobipedError, RuntimeError):
    """An FMU failed to build or to validate (``fobiped_fmu.fmi.build``)."""


class BuildFailed(FobipedError, RuntimeError):
    """The FMUs a run needs could not be built (``fobiped_fmu.app.api.ensure_fmus``)."""


class UnsupportedVersion(FobipedError, ImportError):
    """pythonfmu/pythonfmu3 of a version whose binary was not measured (``fobiped_fmu.fmi.compat``).

    The FMI wrappers work around reference-count bugs of one binary each; another version is refused.
    """


class EngineError(FobipedError, RuntimeError):
    """An external co-simulation engine (libcosim, ecos) failed to load, initialise or step a package."""


class UsageError(Exception):
    """A malformed command-line argument (``fobiped_fmu.app.cli``): the command exits with status 2.

    Not a FobipedError: the command line tells it apart from failures of a run (status 1).
    """
