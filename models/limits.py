"""The control-authority reserve a planned manoeuvre must leave (issue 11 item 5), for any
aircraft: a fraction of each working control's flown travel
(:attr:`models.aircraft.Aircraft.flown_travel`) kept to its nearer stop
(:func:`envelope.reserve.travel_left`).

A steady manoeuvre that needs -18.9 deg of the GTM's +-20 deg aileron leaves the tracking
controller 1.1 deg for gusts, model error and transitions. The default asks 15 % of each working
control's full travel, on either side: for the GTM 6 deg of aileron (|aileron| <= 14 deg),
7.5 deg of elevator, 0.15 of throttle. Each aircraft's own limits live with it
(``models/gtm/limits.py``, ``models/f16/model.py``).
"""
from __future__ import annotations

CONTROL_RESERVE = 0.15     # default reserve: fraction of full travel left to the nearer stop
