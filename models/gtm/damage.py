"""NASA's six damage cases of the GTM T2 (SPEC §11, DamageModels_T2.m values)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DamageCase:
    """One damage case: surfaces whose gain is zero, and mass-property deltas."""

    number: int
    name: str
    zero_gain: tuple[str, ...]
    dweight_lbf: float
    dcg_ft: tuple[float, float, float]            # added to the CG, ARS [ft]
    dinertia_slugft2: tuple[float, ...]           # [Ixx, Iyy, Izz, Ixz, Iyz, Ixy]


def _case(k, name, zero, dw, dcg_in, di):
    return DamageCase(k, name, zero, dw, tuple(x / 12 for x in dcg_in), di)


DAMAGE_CASES = {
    1: _case(1, "rudder off", ("RUDU", "RUDL"), -0.13, (0.126, 0, 0.028),
             (-0.00346, -0.06698, -0.06352, -0.01409, 0.00001, 0.00003)),
    2: _case(2, "vertical tail off", ("RUDU", "RUDL"), -1.31, (1.166, 0, 0.277),
             (-0.03507, -0.57604, -0.54102, -0.13113, 0.00006, 0.00024)),
    3: _case(3, "left outboard flap off", ("FLAPLOB",), -0.09, (0.014, 0.041, 0.001),
             (-0.01018, -0.00120, -0.01137, -0.00009, -0.00027, -0.00347)),
    4: _case(4, "left wing tip (25%) off", ("AILL",), -0.81, (0.148, 0.628, 0.032),
             (-0.25821, -0.01727, -0.27400, -0.00295, -0.01346, -0.05998)),
    5: _case(5, "left elevator off", ("ELLOB", "ELLIB"), -0.07, (0.065, 0.010, 0.004),
             (-0.00097, -0.03391, -0.03467, -0.00188, -0.00029, -0.00510)),
    6: _case(6, "left stabiliser off", ("STAB", "ELLOB", "ELLIB"), -0.59, (0.553, 0.088, 0.032),
             (-0.00918, -0.27315, -0.28049, -0.01559, -0.00265, -0.04370)),
}
