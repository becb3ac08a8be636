"""1976 standard atmosphere, troposphere, standard day (SPEC §8).

Written with CasADi operations so that it serves numeric evaluation and symbolic
graphs alike; inputs and outputs in SI.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from models.units import FT, G0_FTPS2, PSF, RANKINE, SLUG

R_EARTH_FT = 20855531.5            # Earth radius for geopotential altitude [ft]
T_SL_R = 518.67                    # sea-level temperature [degR]
LAPSE_R_PER_FT = 0.00356616        # temperature lapse [degR/ft] (6.5 K/km exactly)
P_SL_PSF = 2116.22                 # sea-level pressure [psf]
R_GAS_FT = 1716.55915670803        # gas constant [ft lbf/(slug degR)]
RHO_SL_SLUGFT3 = 0.0023769         # sea-level density used for sigma [slug/ft^3]
H_TROPOPAUSE_FT = 11000.0 / FT     # geopotential clamp [ft]
H_RANGE_M = (-500.0, 11000.0)      # [m] the altitudes the model is defined at (trims, scenarios, databases)
GAMMA_AIR = 1.4
P_SL = P_SL_PSF * PSF              # [Pa]
SLUGFT3 = SLUG / FT**3             # kg/m^3 per slug/ft^3


@dataclass(frozen=True)
class Air:
    """Air properties at one altitude, SI: rho [kg/m^3], p [Pa], T [K], a [m/s],
    delta = p/p_SL [-], sqrt_sigma = sqrt(rho/rho_SL) [-]."""

    rho: object
    p: object
    T: object
    a: object
    delta: object
    sqrt_sigma: object


def atmosphere(h):
    """Standard atmosphere at geometric altitude h [m] (SPEC §8).

    H = R_E h/(R_E + h) clamped to [0, 11 km];  T = 518.67 - 0.0035662 H [degR];
    p = 2116.22 (T/518.67)^(g/(R lapse)) = ^5.25588 [psf];  rho = p/(R T);  a = sqrt(1.4 R T).
    """
    h_ft = h / FT
    H = R_EARTH_FT * h_ft / (R_EARTH_FT + h_ft)
    H = ca.fmin(ca.fmax(H, 0.0), H_TROPOPAUSE_FT)
    T_r = T_SL_R - LAPSE_R_PER_FT * H
    exponent = G0_FTPS2 / (R_GAS_FT * LAPSE_R_PER_FT)
    p_psf = P_SL_PSF * (T_r / T_SL_R) ** exponent
    rho_slug = p_psf / (R_GAS_FT * T_r)
    a_fps = ca.sqrt(GAMMA_AIR * R_GAS_FT * T_r)
    return Air(
        rho=rho_slug * SLUGFT3,
        p=p_psf * PSF,
        T=T_r * RANKINE,
        a=a_fps * FT,
        delta=p_psf / P_SL_PSF,
        sqrt_sigma=ca.sqrt(rho_slug / RHO_SL_SLUGFT3),
    )

