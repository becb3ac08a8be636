"""Two JetCat P70 engines of the GTM T2 (SPEC §7), static map (trim and linearisation mode)."""
from __future__ import annotations

import casadi as ca
import numpy as np

from models.units import DEG, FT, LBF, SLUGFT2

RPM_POLY = (3.3035538475e-5, -8.354385314499e-3, 1.191126728328792, 31.518959847101669)  # N% of T%
THRUST_POLY = (1.4847593013e-5, 0.0, 0.0, 0.412662356277121)                        # lbf of N%
RAM_DRAG_COEF = 0.010              # per engine, times qbar S (SPEC §7.3)
ANGLES_DEG = {"L": (1.98, 2.22), "R": (1.95, -1.18)}     # (a2 up-tilt, a3 toward +y)
POS_ARS = {"L": np.array([-51.903, -14.20, -7.71]) / 12 * FT,
           "R": np.array([-51.903, 14.20, -7.71]) / 12 * FT}       # [m]
# angular momentum per percent spool: 1230 rpm/% * J_shaft * 2 pi/60 = 1.52755e-3 slug ft^2/s (SPEC §7.6)
J_SHAFT_SLUGFT2 = np.pi * (0.75 / 12) ** 4 / 32 * (6.25 / 12) * 15.2
H_PER_PCT = 1230 * J_SHAFT_SLUGFT2 * 2 * np.pi / 60 * SLUGFT2        # [kg m^2/s per %]


def direction(side: str) -> np.ndarray:
    """Unit thrust vector e = [cos a2 cos a3, sin a3, -sin a2 cos a3] in body axes (SPEC §7.4)."""
    a2, a3 = (x * DEG for x in ANGLES_DEG[side])
    return np.array([np.cos(a2) * np.cos(a3), np.sin(a3), -np.sin(a2) * np.cos(a3)])


def _polyval(c, x):
    out = 0.0
    for ci in c:
        out = out * x + ci
    return out


def spool_pct(throttle_pct):
    """Spool speed [% of 123 000 rpm] of throttle [%] (SPEC §7.1)."""
    return _polyval(RPM_POLY, throttle_pct)


def thrust(throttle, qbar, delta, S):
    """Installed thrust of one engine [N] (SPEC §7.2-7.3):
    F = max(0, T_s(N) delta - 0.010 qbar S), T_s in lbf converted to N.

    throttle : fraction 0..1 ; qbar [Pa] ; delta = p/p_SL ; S [m^2]
    Returns (F [N], spool N [%]).
    """
    n = spool_pct(100.0 * throttle)
    ts = _polyval(THRUST_POLY, n) * LBF
    return ca.fmax(0.0, ts * delta - RAM_DRAG_COEF * qbar * S), n


def forces_moments(throttles, qbar, delta, S, r_cg, omega):
    """Engine force and moment about the CG, body axes (SPEC §7.4-7.6).

    M = sum (r_i - r_cg) x F_i e_i + omega x H, H = sum h_i e_i (the model adds omega x H).
    """
    F = ca.SX.zeros(3) if isinstance(qbar, ca.SX) else ca.MX.zeros(3)
    M, H = 0 * F, 0 * F
    for side, thr in zip("LR", throttles):
        f, n = thrust(thr, qbar, delta, S)
        e = direction(side)
        F = F + f * e
        M = M + ca.cross(ca.DM(POS_ARS[side] - r_cg), f * e)
        H = H + H_PER_PCT * n * e
    return F, M + ca.cross(omega, H)
