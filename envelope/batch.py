"""Compiled CasADi Functions evaluated on batches of columns (the trim's machinery).

A :class:`Batched` wraps one Function: common subexpressions eliminated, JIT-compiled to C
where a compiler exists (the CasADi VM otherwise: same results, slower), and mapped over
threads. A batch of any size is padded to a few sizes (1..8, 16, 32, ..., :data:`CHUNK`) so
that the mapped Functions are built once each, not per batch size; larger batches are
evaluated chunk by chunk.
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile

import casadi as ca
import numpy as np

CHUNK = 4096  # the largest mapped batch; bigger batches are evaluated chunk by chunk


def compile_function(f: ca.Function, jit: bool) -> ca.Function:
    """Common-subexpression elimination, then JIT compilation to C where a compiler exists."""
    f = ca.Function(f.name(), f.sx_in(), ca.cse(f.call(f.sx_in())), f.name_in(), f.name_out())
    if not jit:
        return f
    workdir = tempfile.mkdtemp(prefix="mfeplan-jit-")
    try:
        opts = {"flags": ["-O2"], "verbose": False, "directory": workdir + os.sep, "cleanup": False}
        fj = ca.Function(f.name(), f.sx_in(), f.call(f.sx_in()), f.name_in(), f.name_out(),
                         {"jit": True, "compiler": "shell", "jit_options": opts, "jit_cleanup": False})
        fj(*[np.zeros(f.size_in(i)) for i in range(f.n_in())])
        return fj
    except Exception as exc:  # no C compiler: same results, slower
        print(f"warning: CasADi JIT unavailable ({exc}); using the CasADi VM", file=sys.stderr)
        return f
    finally:                  # the library is loaded by now: we, not CasADi, remove the build files
        shutil.rmtree(workdir, ignore_errors=True)


def bucket(n: int) -> int:
    """Smallest size >= n on the ladder 1..8, 16, 32, ..., CHUNK (few mapped Functions)."""
    return n if n <= 8 else min(CHUNK, 1 << (n - 1).bit_length())


class Batched:
    """One Function evaluated on columns: ``f(*args) -> [outputs]``, each argument (rows, N)."""

    def __init__(self, f: ca.Function, threads: int = 2):
        self.function, self.threads = f, threads
        self._maps: dict[int, ca.Function] = {}

    def mapped(self, n: int) -> ca.Function:
        """``Function.map(n, "thread", threads)``, built once per size."""
        if n not in self._maps:
            f = self.function
            self._maps[n] = f if n == 1 else f.map(n, "thread", self.threads) if self.threads > 1 else f.map(n)
        return self._maps[n]

    def __call__(self, *args) -> list[np.ndarray]:
        n = args[0].shape[1]
        if n > CHUNK:
            parts = [self(*[a[:, i:i + CHUNK] for a in args]) for i in range(0, n, CHUNK)]
            return [np.concatenate(p, axis=1) for p in zip(*parts)]
        size = bucket(n)
        if size != n:
            args = [np.concatenate([a, np.repeat(a[:, -1:], size - n, axis=1)], axis=1) for a in args]
        out = self.mapped(size)(*args)
        out = out if isinstance(out, tuple) else (out,)
        return [o.full()[:, : n * (o.shape[1] // size)] for o in out]
