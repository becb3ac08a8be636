"""The one frame of the planner, the simulator, the files and the figures.

Local north-east-down, flat-earth about the scenario's origin (SPEC §9 writes the equations of
motion in NED; the planner's kinematics, paper eqs. 27-30, are written in the same frame):

* x north [m], y east [m], h altitude above mean sea level [m] (h = -z_NED);
* heading psi [rad] measured clockwise from north: x_dot = V cos(gamma) cos(psi),
  y_dot = V cos(gamma) sin(psi);
* psidot > 0 a right (clockwise seen from above) turn, positive bank right wing down.

Every map shows north up and east right: plot (y, x), never (x, y). Files name their columns
``x_north_m`` and ``y_east_m`` and carry :data:`DESCRIPTION` as an attribute.
"""
from __future__ import annotations

DESCRIPTION = ("local north-east-down: x north [m], y east [m], h altitude [m] (up), heading clockwise from "
               "north [rad], psidot > 0 a right turn")
NORTH_LABEL = "north [km]"
EAST_LABEL = "east [km]"
