"""Layer 6, the closed loop: the connection table and block parameters (table.py), the monolithic
reference loop on the cores (reference.py), the same table as an FMU system (fmu_system.py), the
controller part of the table as one block / one FMU (controller.py)."""
