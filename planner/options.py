"""The planner's options: the ``[planner]`` keys of a scenario (validated by
:meth:`planner.scenario.Scenario.from_dict`), read by every planner role."""
from __future__ import annotations

from dataclasses import dataclass

from models.limits import CONTROL_RESERVE
from planner.gust_response import DESIGN_TURBULENCE
from planner.roles import SEGMENT_BUFFER_M


@dataclass(frozen=True)
class PlannerOptions:
    """One field per ``[planner]`` key, with its default."""

    mode: str = "piecewise"              # or "one-piece" (planner.onepiece)
    continuation: tuple[int, ...] = (20, 100, 200, 300, 400)   # the one-piece plan's meshes [nodes]
    degree: int = 4                      # LGR nodes per interval of the one-piece and guide meshes
    segment_drop_m: float = 200.0        # altitude a real-time segment loses (planner.segments)
    segment_nodes: int = 10              # LGR nodes per interval of a segment's mesh (5 left a 150 s segment
                                         # one quartic per coordinate: its path implied turn rates between the
                                         # nodes that the manoeuvres at them do not fly, and paper.toml flew
                                         # up to 3 km off its plan; with 10, 155 m)
    frozen_envelope: bool = False        # the envelope at the start altitude throughout (the paper's)
    trim_alpha_margin_deg: float = 2.5   # the stall margin: no planned trim alpha above the limit less this,
                                         # in turns too (planner.speed_floor; 0 = none). Measured in the damage
                                         # campaign's first 12 cases (moderate turbulence, +-10 % dispersion):
                                         # left elevator off 1 of 3 flown safely at 0, 2 at 2 deg, 3 at 2.5
    flight_margin: float = 0.03   # inward offset of the planning envelope (normalised by the database's
                                  # V and psidot ranges: 0.03 = 2.2 m/s, 0.84 deg/s): the tracking headroom
    control_reserve: float = CONTROL_RESERVE   # plan in the envelope whose trims keep this fraction of every
                                               # working control's travel (models.limits); 0 = the plain MFE
    tracking_buffer_m: float = SEGMENT_BUFFER_M   # clearance kept above the required on every flown plan, for
                                                  # the 6-DoF aircraft's tracking error (planner.roles)
    resolve_diverged_guides: bool = False   # a guide solve whose multipliers diverge is stopped and solved again,
                                            # MUMPS pivoting for sparsity with the monotone barrier
                                            # (planner.ocp.RESOLVE_DIVERGED). Off by default: in the default
                                            # campaign it took case 40 from 478 to 95 s of planning CPU time and
                                            # the 121 flights with a hold from 3120 to 2637 s, but case 120 was
                                            # refused in flight (docs/main-job.md, twenty-first stop)
    estimate_uncertainty_deg: float = 0.0   # the planning envelope holds at every failure degree within this of
                                            # the estimate: the estimate's slices intersected with those at its
                                            # bounds (envelope.estimator.Estimator.envelope); 0 = the estimate alone
    design_turbulence: str = DESIGN_TURBULENCE   # the air the planner assumes: a failure whose first hold the
                                                 # tracking loop cannot hold in it is refused at the failure
                                                 # (planner.gust_response); "none" turns the check off
