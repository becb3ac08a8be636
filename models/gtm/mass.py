"""GTM T2 mass, CG and inertia, with NASA's damage-case deltas (SPEC §4, §11)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.gtm.geometry import R_CG_ARS
from models.units import FT, G0_FTPS2, LBF, SLUG, SLUGFT2

WEIGHT_LBF = 57.75
# [Ixx, Iyy, Izz, Ixz, Iyz, Ixy] as the model runs it: nominal + fuel-burn constants (SPEC §4, §15.3)
INERTIA_NOMINAL_SLUGFT2 = np.array([1.221, 4.655, 5.587, 0.274, 0.0, 0.006])
INERTIA_FUEL_CONST_SLUGFT2 = np.array([0.001076938008733, 0.002102173236731, 0.001301531989172, 0, 0, 0])


def inertia_tensor(i6) -> np.ndarray:
    """J from [Ixx, Iyy, Izz, Ixz, Iyz, Ixy], products with a minus sign (SPEC §4)."""
    ixx, iyy, izz, ixz, iyz, ixy = i6
    return np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]])


@dataclass(frozen=True)
class MassProperties:
    """mass [kg], CG in the ARS [m], inertia tensor about the CG, body axes [kg m^2]."""

    mass: float
    r_cg: np.ndarray
    J: np.ndarray

    @classmethod
    def t2(cls, damage_case: int = 0) -> "MassProperties":
        """Gear up, full fuel, constant mass (SPEC §4); plus the §11 deltas for a damage case."""
        from models.gtm.damage import DAMAGE_CASES

        w_lbf, r_cg, i6 = WEIGHT_LBF, R_CG_ARS.copy(), INERTIA_NOMINAL_SLUGFT2 + INERTIA_FUEL_CONST_SLUGFT2
        if damage_case:
            d = DAMAGE_CASES[damage_case]
            w_lbf += d.dweight_lbf
            r_cg = r_cg + np.asarray(d.dcg_ft) * FT
            i6 = i6 + np.asarray(d.dinertia_slugft2)
        mass = w_lbf / G0_FTPS2 * SLUG  # m = W/g [slug] -> kg
        assert abs(w_lbf * LBF / mass - G0_FTPS2 * FT) < 1e-9
        return cls(mass=mass, r_cg=r_cg, J=inertia_tensor(i6) * SLUGFT2)
