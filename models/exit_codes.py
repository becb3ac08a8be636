"""One exit-code table for every command (``python -m pipelines.trim``, ``pipelines.database``,
``envelope.train``, ``envelope.evaluate``, ``planner``, ``pipelines.emergency``):

====  =====================================================================================
0     success (for the planners: a plan, and for the main job a plan the 6-DoF flight verdict
      calls flyable)
1     bad input or environment: a one-line message on stderr names what is wrong and what to do
2     no safe trajectory (or a solve that did not converge): the reason on stderr and in the
      summary
3     planned, but the 6-DoF flight's verdict is not "flyable"
130   interrupted (Ctrl-C or SIGTERM); long jobs say how to resume
====  =====================================================================================
"""
from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0
    BAD_INPUT = 1
    NO_SAFE_TRAJECTORY = 2
    NOT_FLYABLE = 3
    INTERRUPTED = 130
