"""One BLAS/OpenMP thread per process: where work runs in parallel, the processes are the parallelism.

On this kind of box (2 cores, shared) two BLAS threads per process made inference 4-40x slower
(`research/snn.md` §1). `one_thread()` limits the processes this one starts (the environment
variables, unless the user set them) and this process itself (OpenBLAS, at run time, so it holds
even after numpy was loaded). The local pool, Ray's workers and `etouch-tools bench` all call it.
"""

from __future__ import annotations

import ctypes
import glob
import os

THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_OPENBLAS_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads")


def one_thread() -> str:
    """Limit child processes (environment) and this one (numpy's OpenBLAS) to one thread; say what
    this process got: "1 (set)" when OpenBLAS took the call, else the variable's value."""
    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")
    import numpy

    for path in glob.glob(os.path.join(os.path.dirname(numpy.__file__), os.pardir, "numpy.libs", "*openblas*")):
        lib = ctypes.CDLL(path)
        for name in _OPENBLAS_SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                setter(1)
                return "1 (set)"
    return os.environ["OPENBLAS_NUM_THREADS"]
