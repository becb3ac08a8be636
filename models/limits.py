"""Control travel as flown, and the control-authority reserve a planned manoeuvre must leave.

One table for the flown aircraft (SPEC §12, simulation mode): servo position limits
elevator [-30, +20] deg, aileron +-20 deg, rudder +-30 deg, and throttle 0 .. 1 (SPEC §10,
the engine's command range). The trim itself is solved against the paper's limits (SPEC §10:
|elevator| <= 30 deg), because in trim mode no servo limit applies; a trim is *flyable with
reserve* only when every working control keeps a fraction of its flown travel to the nearer
stop (:func:`envelope.reserve.travel_left`).

The reserve: a steady manoeuvre that needs -18.9 deg of the +-20 deg aileron leaves the
tracking controller 1.1 deg for gusts, model error and transitions (issue 11 item 5). The
default asks 15 % of each working control's full travel, on either side: 6 deg of aileron
(|aileron| <= 14 deg), 7.5 deg of elevator, 0.15 of throttle.
"""
from __future__ import annotations

import math

from models.units import DEG

# SPEC §10 limits of a steady manoeuvre (the paper's): surfaces as trimmed, and the flight
# condition. They bound the trim (envelope.trim), a jam angle (models.failures: a jam within
# the surface's trimmed travel) and the flight's verdict (alpha and bank, planner.simulate.assess).
TRIM_LIMITS = {"elevator": (-30 * DEG, 30 * DEG), "aileron": (-20 * DEG, 20 * DEG), "rudder": (-30 * DEG, 30 * DEG),
               "phi": (-30 * DEG, 30 * DEG), "alpha": (-math.inf, 10.5 * DEG), "gamma": (-5 * DEG, 5 * DEG),
               "throttle": (0.0, 1.0)}
ALPHA_MAX = TRIM_LIMITS["alpha"][1]          # [rad] the verdict's angle-of-attack limit
PHI_MAX = TRIM_LIMITS["phi"][1]              # [rad] the verdict's bank limit

# SPEC §12 position limits (simulation) and SPEC §10 throttle range, SI
FLOWN_TRAVEL = {"elevator": (-30 * DEG, 20 * DEG), "aileron": (-20 * DEG, 20 * DEG),
                "rudder": (-30 * DEG, 30 * DEG), "throttle": (0.0, 1.0)}
CONTROL_RESERVE = 0.15     # default reserve: fraction of full travel left to the nearer stop
