"""One BLAS thread per process for CasADi's bundled OpenBLAS (IPOPT's MUMPS factorises with it).

OpenBLAS starts one thread per core, and on the small fronts of the planner's NLPs the extra
threads only spin (``sched_yield``): measured on the 2-core developers' machine, the 76-node guide
of the default campaign's case 9 (16-deg jam) ran 60 iterations in 22.3 s of wall time and
43.9 s of CPU time with two threads, and in 22.5 s and 22.5 s with one. The process's CPU time is
what a fixed-latency flight's allowance and every solve's hang guard count
(:mod:`planner.allowance`), and two campaign workers on two cores share them: one thread
halves both, and changes no result. ``OPENBLAS_NUM_THREADS``, where the user sets it, stands.
"""
from __future__ import annotations

import ctypes
import glob
import os


def single_thread() -> int | None:
    """Set CasADi's OpenBLAS to one thread (unless ``OPENBLAS_NUM_THREADS`` is set); returns the
    number of threads it now runs, or None where this CasADi build bundles no OpenBLAS."""
    import casadi

    libs = sorted(glob.glob(os.path.join(os.path.dirname(casadi.__file__), "libcasadi-tp-openblas*")))
    if not libs:
        return None
    lib = ctypes.CDLL(libs[0])
    if "OPENBLAS_NUM_THREADS" not in os.environ:
        lib.openblas_set_num_threads(1)
    return int(lib.openblas_get_num_threads())
