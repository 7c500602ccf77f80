"""Layer 1, the numpy cores: every block of the loop as a plain class (the Core protocol of
docs/architecture.md), no FMI, no scenario files.

    core.py         Port, the input/step checks, evaluate (a step without commit)
    toolkit.py      what the cores share: gains, parameter freezing, channel / permutation /
                    memory-policy checks, sig and its boundary-layer forms, ImpactBoundary
    fractional/     Caputo D^a and Riemann-Liouville D^-a (full memory, sum of exponentials)
    robots/         robot descriptions as data -> generated dynamics -> RobotModel
    plant.py        HybridPlant (fixed-substep RK4, event location on the guard, impact map)
    gait/           TwoLinkGait, RabbitGait
    control/        Fopid, Fsmc, Pid
    estimators/     FractionalEstimator, AdaptiveEstimator
    delay.py        Delay (actuator latency)
    disturbance.py  d_ext(t) and the DisturbanceSource block
    catalogue.py    every block kind: its core, robot binding, parameters, signals, FMUs
"""
