"""Which NLPs a flight solved, and what they cost: the ledger behind ``summary.json``'s ``solves``.

Every :meth:`planner.ocp.OCP.solve` made while :func:`recording` is open is recorded (its role,
mesh size, IPOPT iterations, the process's CPU time, and how it ended). A flight's planning time
is otherwise one number (``planning_cpu_s``); the ledger says where it went: a refusal by the
planning allowance names the solve that took it (the default campaign's cases 40 and 85 spent
it in guide solves stopped by their hang guard), and a slow but safe flight shows which role to
profile.
"""
from __future__ import annotations

import threading
from contextlib import contextmanager
from dataclasses import dataclass


@dataclass(frozen=True)
class SolveRecord:
    """One NLP solve: its role (:mod:`planner.roles`), nodes, IPOPT iterations, the process's
    CPU time [s], whether it gave a usable answer, and its status as the planner words it."""

    role: str
    nodes: int
    iterations: int
    cpu_s: float
    success: bool
    status: str


# the ledgers being recorded, per thread (nested recordings each get every solve; flights flown side by
# side in one process, a Dask worker's threads, each get their own)
_THREAD = threading.local()


def _open() -> list[list[SolveRecord]]:
    if not hasattr(_THREAD, "ledgers"):
        _THREAD.ledgers = []
    return _THREAD.ledgers


@contextmanager
def recording():
    """A list that receives a :class:`SolveRecord` for every solve this thread makes while the
    context lasts."""
    records: list[SolveRecord] = []
    ledgers = _open()
    ledgers.append(records)
    try:
        yield records
    finally:
        ledgers.remove(records)


def record(rec: SolveRecord) -> None:
    """Append ``rec`` to every ledger this thread has open (called by :meth:`planner.ocp.OCP.solve`)."""
    for records in _open():
        records.append(rec)


def summary(records: list[SolveRecord]) -> dict:
    """The ledger as ``summary.json`` holds it: per role the solves, how many failed, their
    iterations and CPU time [s]; and the slowest solve (None without any)."""
    roles: dict[str, dict] = {}
    for r in records:
        s = roles.setdefault(r.role, {"solves": 0, "failed": 0, "iterations": 0, "cpu_s": 0.0})
        s["solves"] += 1
        s["failed"] += not r.success
        s["iterations"] += r.iterations
        s["cpu_s"] += r.cpu_s
    slow = max(records, key=lambda r: r.cpu_s, default=None)
    return {"by_role": roles,
            "slowest": None if slow is None else {"role": slow.role, "nodes": slow.nodes,
                                                  "iterations": slow.iterations, "cpu_s": slow.cpu_s,
                                                  "success": slow.success, "status": slow.status}}
