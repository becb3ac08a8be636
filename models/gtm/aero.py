"""Aerodynamic coefficient build-up of the GTM T2 (SPEC §6), as CasADi expressions.

Inputs are SI (rad, rad/s, m/s); NASA's tables are indexed in degrees, so angles are
converted where they enter a lookup. Outputs are body-axis coefficients
[CX, CY, CZ, Cl, Cm, Cn] about the 25 % MAC moment reference (SPEC §2-§3).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.gtm.geometry import B_FT, CBAR_FT
from models.gtm.tables import AeroTables, clip_to
from models.units import DEG, FT

# Surface layout of the control vector (SPEC §6.3): 17 deflections [rad] and the gear [0/1].
SURFACES = ("ELLOB", "ELLIB", "ELRIB", "ELROB", "STAB", "AILL", "AILR", "RUDU", "RUDL",
            "SPLLOB", "SPLLIB", "SPLRIB", "SPLROB", "FLAPLOB", "FLAPLIB", "FLAPRIB", "FLAPROB", "GEAR")
IDX = {name: i for i, name in enumerate(SURFACES)}

MIRROR = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])            # CY, Cl, Cn change sign
RUDDER_SPLIT = {"RUDU": np.array([0.5, 0.5, 0.5, 0.67, 0.67, 0.5]),
                "RUDL": np.array([0.5, 0.5, 0.5, 0.33, 0.33, 0.5])}
SPOILER_SPLIT = {"inboard": np.array([0.45, 0.45, 0.45, 0.26, 0.45, 0.26]),
                 "outboard": np.array([0.55, 0.55, 0.55, 0.74, 0.55, 0.74])}
ELEVATOR_ARM = {"ELLOB": -0.07, "ELLIB": -0.03, "ELRIB": 0.03, "ELROB": 0.07}
ELEVATOR_SHARE = 0.25
TAS_KT_PER_FPS = 0.592487          # the model's knots factor (SPEC §1)
VNORM_FPS_PER_KT = 1.689           # rate normalisation speed (SPEC §6.6)
OMEGA_HAT_MAX = 0.5                # rotary-balance saturation (SPEC §6.4)


@dataclass(frozen=True)
class AeroBreakdown:
    """Coefficient parts (each a 6-vector) and the rate-blending diagnostics of SPEC §6.4."""

    basic: ca.SX
    surfaces: ca.SX
    rates: ca.SX
    per_surface: ca.SX      # 6 x 18, columns in SURFACES order
    blend_case: ca.SX
    omega: ca.SX            # rotation rate about the velocity vector [rad/s]
    osc: ca.SX              # residual oscillatory rates [rad/s]

    @property
    def total(self):
        return self.basic + self.surfaces + self.rates


def _vec6(cx=0, cy=0, cz=0, cl=0, cm=0, cn=0):
    return ca.vertcat(cx, cy, cz, cl, cm, cn)


def _is_zero(x) -> bool:
    """True when x is structurally the number 0 (a float or a constant SX/MX)."""
    if isinstance(x, (int, float)):
        return x == 0
    return bool(x.is_zero()) if hasattr(x, "is_zero") else False


class _Lookups:
    """Evaluates each distinct table lookup once per expression graph.

    Grouped controls feed the same symbol to several segments (all four elevators, both
    rudder halves); a lookup with identical arguments is computed once and reused.
    A lookup whose deflection argument is structurally zero returns exact zeros: every
    increment table is zero at zero deflection (SPEC §5, checked on load).
    """

    def __init__(self):
        self._seen = []

    def __call__(self, table, *args):
        for tab, old, value in self._seen:
            if tab is table and all(_same(a, b) for a, b in zip(args, old)):
                return value
        value = table(*args)
        self._seen.append((table, args, value))
        return value


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) or isinstance(b, (int, float)):
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and a == b
    return bool(ca.is_equal(a, b, 2))


def rudder_segment(look: _Lookups, t: AeroTables, a_deg, b_deg, d_deg):
    """Whole-rudder increment with NASA's mirror rule (SPEC §6.3): the table holds d <= 0;
    d >= 0 is M·dC6_rud(alpha, -beta, -|d|)."""
    if _is_zero(d_deg):
        return ca.DM.zeros(6)
    # in each branch the argument equals NASA's (d<0: d; d>=0: -|d| = -d), written so that
    # the derivative at d = 0 is the one-sided slope rather than the zero of d|d|/dd
    neg = look(t.rudder, a_deg, b_deg, d_deg)
    pos = MIRROR * look(t.rudder, a_deg, -b_deg, -d_deg)
    return ca.if_else(d_deg >= 0, pos, neg)


def kalviste_blend(alpha, beta, p, q, r):
    """Split body rates into rotation about the velocity vector and oscillatory rates
    (hybrid Kalviste blending, SPEC §6.4). Returns (case, Omega, [p, q, r]_osc)."""
    ca_cb = ca.cos(alpha) * ca.cos(beta)
    sa_cb = ca.sin(alpha) * ca.cos(beta)
    ok1 = ca.logic_and(ca_cb != 0, p != 0)
    om1 = p / ca.if_else(ca_cb != 0, ca_cb, 1.0)
    r1 = r - om1 * sa_cb
    case1 = ca.logic_and(ok1, ca.logic_and(ca.fabs(r1) <= ca.fabs(r), r1 * r >= 0))
    ok2 = ca.logic_and(sa_cb != 0, r != 0)
    om2 = r / ca.if_else(sa_cb != 0, sa_cb, 1.0)
    p2 = p - om2 * ca_cb
    case2 = ca.logic_and(ok2, ca.logic_and(ca.fabs(p2) <= ca.fabs(p), p2 * p >= 0))
    case = ca.if_else(case2, 2, ca.if_else(case1, 1, 3))
    omega = ca.if_else(case2, om2, ca.if_else(case1, om1, 0.0))
    osc_p = ca.if_else(case2, p - omega * ca_cb, ca.if_else(case1, 0.0, p))
    osc_q = q - omega * ca.sin(beta)
    osc_r = ca.if_else(case2, 0.0, ca.if_else(case1, r - omega * sa_cb, r))
    return case, omega, ca.vertcat(osc_p, osc_q, osc_r)


def coefficients(t: AeroTables, alpha, beta, V, pqr, surf, damage_case: int = 0,
                 stall_asymmetry: bool = False) -> AeroBreakdown:
    """Total aerodynamic coefficients C = C_basic + C_surfaces + C_rates (SPEC §6.1-§6.7).

    Parameters
    ----------
    alpha, beta : angle of attack and sideslip [rad]
    V : true airspeed [m/s]
    pqr : body rates [rad/s] (3-vector)
    surf : 18 surface values in ``SURFACES`` order [rad; gear 0/1]
    damage_case : NASA damage case 0 (none) or 1..6 (SPEC §11), structural
    """
    look = _Lookups()
    a, b = alpha / DEG, beta / DEG
    minus_b = -b
    s = [surf[i] / DEG for i in range(17)] + [surf[17]]
    gains = np.ones(18)
    if damage_case:
        from models.gtm.damage import DAMAGE_CASES
        for name in DAMAGE_CASES[damage_case].zero_gain:
            gains[IDX[name]] = 0.0

    # §6.2 basic airframe (dC3_sym is all zeros in NASA's file, checked on load)
    basic = t.basic(a, b)
    if damage_case:
        ad, bd = t.axes["damage"]
        basic = basic + t.damage_bas[damage_case - 1](clip_to(a, ad), clip_to(b, bd))

    # §6.3 control surfaces: 18 six-vectors
    cols = [None] * 18
    zero6 = ca.DM.zeros(6)
    stab = s[IDX["STAB"]]
    e0 = ca.DM.zeros(3) if _is_zero(stab) else look(t.elevator, a, b, stab, 0.0)
    cols[IDX["STAB"]] = _vec6(cx=e0[0], cz=e0[1], cm=e0[2])
    for name, arm in ELEVATOR_ARM.items():
        e = s[IDX[name]]
        if _is_zero(e) and _is_zero(stab):
            cols[IDX[name]] = zero6
            continue
        d = ELEVATOR_SHARE * (look(t.elevator, a, b, stab, e) - e0)
        cols[IDX[name]] = _vec6(cx=d[0], cz=d[1], cm=d[2], cl=arm * d[1], cn=-arm * d[0])
    ail_r, ail_l = s[IDX["AILR"]], s[IDX["AILL"]]
    cols[IDX["AILR"]] = zero6 if _is_zero(ail_r) else look(t.aileron, a, b, ail_r)
    cols[IDX["AILL"]] = zero6 if _is_zero(ail_l) else MIRROR * look(t.aileron, a, minus_b, ail_l)
    for name, split in RUDDER_SPLIT.items():
        cols[IDX[name]] = split * rudder_segment(look, t, a, b, s[IDX[name]])
    for name in ("SPLLOB", "SPLLIB", "SPLRIB", "SPLROB"):
        d = s[IDX[name]]
        if _is_zero(d):
            cols[IDX[name]] = zero6
            continue
        raw = look(t.spoiler, a, b, d) if name.startswith("SPLR") else MIRROR * look(t.spoiler, a, minus_b, d)
        cols[IDX[name]] = SPOILER_SPLIT["inboard" if name.endswith("IB") else "outboard"] * raw
    for name in ("FLAPLOB", "FLAPLIB", "FLAPRIB", "FLAPROB"):
        cols[IDX[name]] = t.flaps[name.lower()] * s[IDX[name]]
    if _is_zero(s[IDX["GEAR"]]):
        cols[IDX["GEAR"]] = zero6
    else:
        g = t.gear_down(a)
        gear = ca.if_else(s[IDX["GEAR"]] != 0, 1.0, 0.0)
        cols[IDX["GEAR"]] = gear * _vec6(cx=g[0], cz=g[1], cm=g[2])
    per_surface = ca.horzcat(*[gains[i] * cols[i] for i in range(18)])
    surfaces = ca.sum2(per_surface)

    # §6.4-§6.6 rate terms
    v_n = VNORM_FPS_PER_KT * ca.fmin(ca.fmax(TAS_KT_PER_FPS * V / FT, 1.0), 1e4)   # [ft/s]
    p, q, r = pqr[0], pqr[1], pqr[2]
    if damage_case == 0:
        case, omega, osc = kalviste_blend(alpha, beta, p, q, r)
        ph, qh, rh = osc[0] * B_FT / (2 * v_n), osc[1] * CBAR_FT / (2 * v_n), osc[2] * B_FT / (2 * v_n)
        wh = ca.fmin(ca.fmax(omega * B_FT / (2 * v_n), -OMEGA_HAT_MAX), OMEGA_HAT_MAX)
        P, Q, R = t.p(a, ph), t.q(a, qh), t.r(a, rh)
        rates = (_vec6(cy=P[0], cl=P[1], cn=P[2]) + _vec6(cx=Q[0], cz=Q[1], cm=Q[2])
                 + _vec6(cy=R[0], cl=R[1], cn=R[2]) + look(t.rotary, a, wh, b))
    else:  # §6.5: no blending, no rotary term, clipped tables scaled per damage case
        case, omega, osc = ca.SX(3), ca.SX(0), ca.vertcat(p, q, r)
        ph, qh, rh = p * B_FT / (2 * v_n), q * CBAR_FT / (2 * v_n), r * B_FT / (2 * v_n)
        k = damage_case - 1
        (pa, pp), (qa, qq), (ra, rr) = t.axes["p"], t.axes["q"], t.axes["r"]
        P = t.p(clip_to(a, pa), clip_to(ph, pp))
        Q = t.q(clip_to(a, qa), clip_to(qh, qq))
        R = t.r(clip_to(a, ra), clip_to(rh, rr))
        a_sc = clip_to(a, t.axes["ddscale_alpha"])
        sc_p, sc_q, sc_r = (f(a_sc) for f in t.damage_scale[k])
        rates = (sc_p * _vec6(cy=P[0], cl=P[1], cn=P[2]) + sc_q * _vec6(cx=Q[0], cz=Q[1], cm=Q[2])
                 + sc_r * _vec6(cy=R[0], cl=R[1], cn=R[2]))
        inc = t.damage_inc[k](a)
        rates = rates + _vec6(cy=inc[0] * ph + inc[1] * qh + inc[2] * rh)

    if stall_asymmetry:  # §6.7, off in NASA's defaults
        w_a = ca.fmax(0.0, 1.0 - ca.fabs(a - 13.5))
        w_b = ca.fmin(1.0, ca.fmax(0.0, 2.0 - ca.fabs(b)))
        rates = rates + _vec6(cl=0.01 * w_a * w_b)

    return AeroBreakdown(basic=basic, surfaces=surfaces, rates=rates, per_surface=per_surface,
                         blend_case=case, omega=omega, osc=osc)
