"""Every flown manoeuvre trims: each piece is re-trimmed before it is flown, and repaired where
the impaired aircraft cannot trim one of its manoeuvres.

The planning envelope is an estimate. Where it admits a manoeuvre that the aircraft (with the
failure the planner believes) cannot trim, the tracking controller has no trim to fly there:
:class:`planner.closedloop.Schedule` flies between the trimmed neighbours, an untrimmed stretch
of the plan is flown blind. Measured on ``scenarios/aileron-left.toml``: 9 of 254 commanded
manoeuvres, at gamma -4.5 .. -5 deg and 57-62 m/s, did not trim (at idle thrust the aircraft
descends steadily at 60 m/s no steeper than -4.7 deg, :func:`envelope.trim` by continuation),
were flown all the same, and in one run the flight was unsafe (alpha 11.1 deg at 59 s).

:class:`TrimCheck` re-trims a solution's manoeuvres exactly as the flight will
(:func:`planner.retrim.retrim`, with the planning trimmer) and, for each that is not in the MFE
(:func:`envelope.membership.in_mfe`), finds a :class:`Cut`: the least move of one of V, gamma,
psidot toward the envelope's core (the slice centroid for V and psidot, level flight for gamma),
in :data:`STEPS`, after which the manoeuvre trims; the cut bounds that control at that node (a
variable bound of the NLP: nothing is rebuilt). A piece is solved again, warm, with its cuts, up
to :data:`TRIM_REPAIRS` times (:meth:`planner.segments.Piece.plan`); a manoeuvre without a cut,
or one still untrimmed after the repairs, fails the piece, and the stream's fallbacks follow (a
fresh guide; in flight, a recovery hold) or a refusal naming the manoeuvre: never a flown
manoeuvre without a trim.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envelope.membership import in_mfe
from envelope.trim import STATUS_NAMES, Trimmer
from models.units import DEG

STEPS = (0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)   # fractions of the way to the core tried, per control
TRIM_REPAIRS = 2                                  # a piece is solved again with its cuts at most this often
CONTROLS = ("V", "gamma", "psidot")


@dataclass(frozen=True)
class Cut:
    """Control ``control`` (0 V, 1 gamma, 2 psidot) at node ``node`` bounded from below
    (``lower``) or above by ``value`` [SI]: the manoeuvre moved there trims."""

    node: int
    control: int
    lower: bool
    value: float

    def describe(self) -> str:
        name = CONTROLS[self.control]
        v = f"{self.value:.1f} m/s" if self.control == 0 else f"{self.value / DEG:.2f} deg" + (
            "/s" if self.control == 2 else "")
        return f"{name} {'>=' if self.lower else '<='} {v} at node {self.node}"


@dataclass(frozen=True)
class Untrimmed:
    """A manoeuvre that does not trim: its node, altitude [m], V [m/s], gamma [rad], psidot
    [rad/s] and why (the trim's status; "unstable and uncontrollable" for a trim outside the MFE
    on that count)."""

    node: int
    h: float
    V: float
    gamma: float
    psidot: float
    why: str

    def describe(self) -> str:
        return (f"node {self.node}: h {self.h:.0f} m, V {self.V:.1f} m/s, gamma {self.gamma / DEG:.2f} deg, "
                f"psidot {self.psidot / DEG:.2f} deg/s ({self.why})")


class TrimCheck:
    """The re-trim check of flown solutions against ``trimmer`` (the planned failure), with the
    cuts toward the core of ``constraint`` (:class:`planner.envelope_constraint.EnvelopeConstraint`)."""

    def __init__(self, trimmer: Trimmer, constraint):
        self.trimmer, self.constraint = trimmer, constraint

    def untrimmed(self, sol) -> list[Untrimmed]:
        """The manoeuvres of ``sol`` (a :class:`planner.ocp.Solution`) that do not trim in the MFE:
        each node's at its altitude, and the last held to the end state (as the flight re-trims it)."""
        from planner.retrim import retrim

        t = np.r_[sol.t_nodes, sol.t[-1]]
        U = np.vstack([sol.U, sol.U[-1:]])
        hist = retrim(self.trimmer, t, sol.X, U)
        out: dict[int, Untrimmed] = {}
        for i in np.flatnonzero(~hist.in_mfe):
            node = min(int(i), len(sol.U) - 1)
            why = STATUS_NAMES[int(hist.status[i])] if hist.status[i] else "unstable and uncontrollable"
            out.setdefault(node, Untrimmed(node, float(sol.X[i, 2]), *map(float, U[i]), why))
        return list(out.values())

    def cut(self, bad: Untrimmed) -> Cut | None:
        """The least move of one control of ``bad`` toward the envelope's core after which it
        trims in the MFE (moves normalised by the envelope's V and psidot ranges and the gamma
        range); None where no step of :data:`STEPS` trims."""
        ec = self.constraint
        u = np.array([bad.V, bad.gamma, bad.psidot])
        cV, cP = ec.center(bad.h, bad.gamma)
        g0, g1 = ec.gamma_bounds
        core = np.array([cV, float(np.clip(0.0, g0, g1)), cP])
        scale = np.array([ec.scale[0], g1 - g0, ec.scale[1]])
        cand, moves, which = [], [], []
        for j in range(3):
            if abs(core[j] - u[j]) <= 1e-9 * scale[j]:
                continue
            for s in STEPS:
                c = u.copy()
                c[j] = u[j] + s * (core[j] - u[j])
                cand.append(c)
                moves.append(abs(c[j] - u[j]) / scale[j])
                which.append(j)
        if not cand:
            return None
        C = np.array(cand)
        b = self.trimmer.trim_points(np.full(len(C), bad.h), C[:, 0], C[:, 1], C[:, 2])
        ok = in_mfe(b.status, b.stable, b.controllable)
        if not ok.any():
            return None
        k = min(np.flatnonzero(ok), key=lambda i: moves[i])
        j = which[k]
        return Cut(bad.node, j, bool(core[j] > u[j]), float(C[k, j]))
