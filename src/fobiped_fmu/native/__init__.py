"""Native (C99) FMUs of every block: kernels checked number for number against the Python cores.

    native.harness    NativeCore(model, **overrides) / python_core(...): a kernel through ctypes
    native.build      build_native(model, dest) / build_all_native(dest): FMI 2.0 CS FMUs (no Python)
    native.modeldesc  the interface of an FMU (the pythonfmu FMU's variables) with the kernels' indices
    native.toolchain  the C sources, their fob-deps, the compiler
"""
