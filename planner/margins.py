"""Every margin between the estimated envelope and the manoeuvres the planner may choose, in one
place (issue 14 item 5).

Three inward offsets stack, each for its own reason, all in the coordinates the estimator uses:
V and psidot normalised by the MFE database's ranges (a margin of 0.01 on the GTM's 26 .. 100 m/s
and -16 .. 12 deg/s is 0.74 m/s and 0.28 deg/s):

1. ``estimator``: the estimator's calibrated conservative margin (``conservative_margin`` in its
   ``meta.json``, leave-one-degree-out at training, :mod:`envelope.train`; for a table calibrated on a
   held-out database, the margin of the degrees planned, ``Estimator.margin_at``): how far its boundary
   may lie outside the true one for a failure it was not trained on. 0 for ``--plain-envelope``.
2. ``flight``: the scenario's ``[planner] flight_margin`` (default 0.03): headroom for the
   tracking controller, which flies the manoeuvres in gusts and with model error.
3. ``constraint``: kept inside the NLP's smooth boundary (:class:`planner.envelope_constraint.
   EnvelopeConstraint`): the nodes are held this far inside, for the path between them and the
   spline's own slack.

The first two move the estimator's boundary points inward along their normals
(:meth:`envelope.estimator.Estimator.conservative`); the third is a radial offset in the polar
constraint. The summary of every plan records all three (``planning_margins``).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

CONSTRAINT_MARGIN = 0.01        # normalised; the NLP's slack inside its smooth boundary


@dataclass(frozen=True)
class PlanningMargins:
    """The three margins (module docstring), normalised by the database's V and psidot ranges."""

    estimator: float
    flight: float
    constraint: float = CONSTRAINT_MARGIN

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not value >= 0.0:
                raise ValueError(f"planning margin {name} must be >= 0, got {value}")

    @property
    def boundary(self) -> float:
        """The inward offset of the estimator's boundary points: estimator + flight."""
        return self.estimator + self.flight

    @property
    def total(self) -> float:
        return self.estimator + self.flight + self.constraint

    def as_dict(self) -> dict:
        return {**asdict(self), "total": self.total, "units": "normalised by the MFE database's V and psidot ranges"}
