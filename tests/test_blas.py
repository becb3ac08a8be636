"""One OpenBLAS thread per process (models.blas): the threads a fixed-latency flight's CPU
allowance would otherwise count twice. Each check in a fresh interpreter, since the thread count
is the process's."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from models.blas import single_thread

COUNT = ("import ctypes, glob, os, casadi; {pre}"
         "lib = ctypes.CDLL(sorted(glob.glob(os.path.join(os.path.dirname(casadi.__file__), "
         "'libcasadi-tp-openblas*')))[0]); print(lib.openblas_get_num_threads())")


def _threads(pre: str, **env) -> int:
    e = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"} | env
    out = subprocess.run([sys.executable, "-c", COUNT.format(pre=pre)], capture_output=True, text=True, env=e,
                         check=True)
    return int(out.stdout.split()[-1])


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="OpenBLAS starts one thread on one core anyway")
@pytest.mark.skipif(single_thread() is None, reason="this CasADi build bundles no OpenBLAS")
def test_importing_the_models_leaves_one_blas_thread():
    assert _threads("import models; ") == 1
    assert _threads("") > 1                                     # control: casadi alone starts one per core
    assert _threads("import models; ", OPENBLAS_NUM_THREADS="2") == 2     # the user's setting stands
