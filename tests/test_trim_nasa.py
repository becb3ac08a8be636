"""Level trims and longitudinal modes against NASA's published values (SPEC §14):
h = 800 ft, standard day, wings level, beta = 0, rudder and aileron free, gamma = 0."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from models.atmosphere import atmosphere
from envelope.trim import STEP_X8
from models.units import DEG, FT, KT

H = 800 * FT
SQRT_SIGMA = float(atmosphere(H).sqrt_sigma)

# Example 2 by EAS: EAS kt -> (alpha deg, elevator deg, throttle %); None: hidden in NASA's plot
BY_EAS = {46: (26.90, -22.0, 94.9), 48: (24.07, -17.95, 88.5), 50: (21.45, -14.57, 82.9),
          52: (18.61, -12.17, 75.8), 54: (13.81, -3.1, 53.0), 56: (11.51, -2.6, 37.1),
          58: (10.20, -2.45, 30.3), 60: (9.33, -2.1, 30.4), 70: (6.60, -0.59, 32.4),
          80: (4.86, 0.82, 33.6), 90: (3.66, 1.91, 36.5), 100: (None, 2.78, 42.4),
          110: (2.13, 3.32, 49.9), 120: (1.69, 3.77, 56.7), 130: (1.36, None, 64.0)}
# Example 2 by alpha: alpha deg -> (EAS kt, elevator deg, throttle %)
BY_ALPHA = {2: (111.3, 3.36, 50.95), 4: (85.95, 1.50, 34.6), 6: (72.65, -0.21, 34.2),
            8: (64.46, -1.53, 30.3), 10: (58.53, -2.35, 29.3), 12: (55.46, -2.76, 41.35),
            14: (None, -3.58, 54.4), 16: (53.41, -8.24, 65.7), 18: (52.59, -11.68, 74.1),
            20: (51.16, -13.31, 79.8), 22: (49.52, -15.28, 84.3), 24: (48.09, -17.98, 88.4),
            26: (46.66, -20.64, 92.9), 28: (45.43, -22.89, 97.2)}
# Example 3 at alpha 2 and 4 deg: (phugoid f Hz, zeta, short-period f Hz, zeta)
MODES = {2: (0.0302, 0.200, 1.582, 0.442), 4: (0.0422, 0.093, 1.231, 0.423)}
TOL_ALPHA_DEG, TOL_ELEV_DEG, TOL_THR_PCT, TOL_EAS_KT = 0.15, 0.3, 0.3, 0.3


def tas(eas_kt: float) -> float:
    """True airspeed [m/s] of an equivalent airspeed in the model's knots (SPEC §1, §8)."""
    return eas_kt * KT / SQRT_SIGMA


class LevelTrims:
    """Level trims at 800 ft by continuation in speed from a cold trim at 130 kt EAS (the
    high-alpha trims beyond stall are reached only from their neighbours)."""

    def __init__(self, trimmer):
        self.tr = trimmer
        self.done = {}   # V -> TrimResult
        self.at(tas(130))

    def at(self, V: float):
        if V in self.done:
            return self.done[V]
        if not self.done:
            r = self.tr.trim(H, V, 0.0, 0.0)
        else:
            near = min(self.done, key=lambda v: abs(v - V))
            steps = np.linspace(near, V, int(np.ceil(abs(V - near) / 0.25)) + 1)[1:]
            r = self.done[near]
            for v in steps:
                r = self.tr.trim(H, float(v), 0.0, 0.0, guess=r)
                assert r.status != 1, f"continuation lost the trim at V = {v:.3f} m/s"
                self.done[float(v)] = r
        self.done[V] = r
        return r

    def with_alpha(self, alpha_deg: float):
        """The level trim whose alpha is alpha_deg: root of alpha(V) - alpha_deg."""
        ref = {3: 96.1, 14: 54.0}.get(alpha_deg) or BY_ALPHA[alpha_deg][0]
        V = brentq(lambda v: self.at(v).alpha / DEG - alpha_deg, tas(ref - 3), tas(ref + 3), xtol=1e-9)
        return self.at(V)


@pytest.fixture(scope="module")
def level(trimmer):
    return LevelTrims(trimmer("none"))


def test_example1_alpha_3deg(level):
    """example1.m: alpha = 3 deg trims at u = 163.92 ft/s, w = 8.6 ft/s (EAS 96.1 kt)."""
    r = level.with_alpha(3)
    u, w = r.V * np.cos(r.alpha) / FT, r.V * np.sin(r.alpha) / FT
    assert u == pytest.approx(163.92, abs=0.3 / 0.592487)
    assert w == pytest.approx(8.6, abs=0.05)
    assert r.V / KT * SQRT_SIGMA == pytest.approx(96.1, abs=TOL_EAS_KT)


@pytest.mark.parametrize("eas", sorted(BY_EAS, reverse=True))
def test_example2_level_trim_by_eas(level, eas):
    alpha, elev, thr = BY_EAS[eas]
    r = level.at(tas(eas))
    assert r.status != 1 and r.beta == 0.0 and r.residual < 1e-9
    if alpha is not None:
        assert r.alpha / DEG == pytest.approx(alpha, abs=TOL_ALPHA_DEG)
    if elev is not None:
        assert r.elevator / DEG == pytest.approx(elev, abs=TOL_ELEV_DEG)
    assert 100 * r.throttle == pytest.approx(thr, abs=TOL_THR_PCT)


@pytest.mark.parametrize("alpha", sorted(BY_ALPHA))
def test_example2_level_trim_by_alpha(level, alpha):
    eas, elev, thr = BY_ALPHA[alpha]
    r = level.with_alpha(alpha)
    if eas is not None:
        assert r.V / KT * SQRT_SIGMA == pytest.approx(eas, abs=TOL_EAS_KT)
    assert r.elevator / DEG == pytest.approx(elev, abs=TOL_ELEV_DEG)
    assert 100 * r.throttle == pytest.approx(thr, abs=TOL_THR_PCT)


def longitudinal_modes(trimmer, r, alpha_side: str = "central"):
    """Phugoid and short period of the 4x4 (V, alpha, q, theta) truncation of the linearised
    8-state model: [(f_n [Hz], zeta), (f_n, zeta)]. At beta = 0 the map (u, w) <-> (V, alpha)
    decouples from v, so this truncation is similar to NASA's (u, w, q, theta) one.
    ``alpha_side="upper"`` takes the alpha column one-sided from above (the trims sit on alpha
    breakpoints, where NASA's linearisation takes one side, SPEC §10, §14)."""
    x8 = np.array([r.V, r.alpha, r.beta, r.p, r.q, r.r, r.phi, r.theta])[:, None]
    g = np.array([r.elevator, r.aileron, r.rudder, r.throttle])[:, None]
    A = trimmer.linearise(x8, g, np.array([r.h])).A[0]
    if alpha_side == "upper":
        d = np.zeros((8, 1))
        d[1] = STEP_X8[1]
        f = trimmer.problem.f8
        A[:, 1] = (np.array(f(x8 + d, g, r.h).full()) - np.array(f(x8, g, r.h).full())).ravel() / d[1, 0]
    lon = [0, 1, 4, 7]
    lam = np.linalg.eigvals(A[np.ix_(lon, lon)])
    lam = lam[lam.imag > 0]
    assert lam.size == 2, f"expected two oscillatory longitudinal modes, got {lam}"
    lam = lam[np.argsort(np.abs(lam))]
    return [(abs(z) / (2 * np.pi), -z.real / abs(z)) for z in lam]


@pytest.mark.parametrize("alpha", sorted(MODES))
@pytest.mark.parametrize("side,rel", [("upper", 0.03), ("central", 0.05)])
def test_example3_longitudinal_modes(level, trimmer, alpha, side, rel):
    """NASA's side (from above at alpha = 2 and 4 deg) within 3 %; the central differences
    used for classification (mean of both slopes) within 5 % (SPEC §14: about 4 %)."""
    (fp, zp), (fs, zs) = longitudinal_modes(trimmer("none"), level.with_alpha(alpha), side)
    fp0, zp0, fs0, zs0 = MODES[alpha]
    for got, ref in ((fp, fp0), (zp, zp0), (fs, fs0), (zs, zs0)):
        assert got == pytest.approx(ref, rel=rel)
