"""The GTM T2's failure catalogue (SPEC §11): which segments jam together, their travel, and
NASA's six damage cases (:mod:`models.gtm.damage`)."""
from __future__ import annotations

from models.failures import FailureCatalogue
from models.gtm.damage import DAMAGE_CASES
from models.gtm.limits import TRIM_LIMITS
from models.units import DEG

JAM_SEGMENTS = {
    "rudder": (("RUDU", 1), ("RUDL", 1)), "rudder-upper": (("RUDU", 1),), "rudder-lower": (("RUDL", 1),),
    "aileron": (("AILR", 1), ("AILL", -1)), "aileron-left": (("AILL", 1),), "aileron-right": (("AILR", 1),),
    "elevator": (("ELLOB", 1), ("ELLIB", 1), ("ELRIB", 1), ("ELROB", 1)),
    "elevator-left": (("ELLOB", 1), ("ELLIB", 1)), "elevator-right": (("ELRIB", 1), ("ELROB", 1)),
}
# the bound on a jam: the surface's trimmed travel (SPEC §10 limits) [deg]
TRAVEL_DEG = {k: round(max(-lo, hi) / DEG, 9) for k, (lo, hi) in TRIM_LIMITS.items()
              if k in ("rudder", "aileron", "elevator")}
FAILURES = FailureCatalogue(JAM_SEGMENTS, TRAVEL_DEG, DAMAGE_CASES)
