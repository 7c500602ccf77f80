"""fobiped_fmu: fractional-order robust control of hybrid port-Hamiltonian bipeds as FMI components.

See README.md for the commands and docs/architecture.md for the layers and contracts.
"""

__version__ = "0.1.0"
