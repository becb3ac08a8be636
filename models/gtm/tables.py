"""NASA's aero tables as CasADi interpolants (SPEC §5, §6.1).

Every table becomes one ``casadi.interpolant(..., "linear", ...)``: multilinear inside
the grid and linear extrapolation outside it, which is NASA's "linear point-slope"
rule and equals scipy's ``RegularGridInterpolator(fill_value=None)``. Tables that NASA
holds at their end values (damage increments, rate tables in a damage case) are
clipped by the caller (:func:`clip_to`). Selector axes (damage case, gear, p/q/r) are
sliced with numpy before an interpolant is built.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.gtm import aerodb


@dataclass(frozen=True)
class Lookup:
    """A table lookup called with one argument per axis: ``table(alpha_deg, beta_deg)``."""

    function: ca.Function

    def __call__(self, *coords):
        return self.function(ca.vertcat(*coords))


def interpolant(name: str, axes: list[np.ndarray], values: np.ndarray) -> Lookup:
    """Multilinear interpolant of ``values`` (shape ``axes... x n_out``), linear extrapolation.

    CasADi wants the output index fastest and the grid axes in Fortran order.
    """
    values = np.asarray(values, dtype=float)
    if values.ndim == len(axes):
        values = values[..., None]
    flat = np.moveaxis(values, -1, 0).ravel(order="F")
    return Lookup(ca.interpolant(name, "linear", [np.asarray(a, float) for a in axes], flat))


def clip_to(x, axis: np.ndarray):
    """Hold-end-value rule: clip the lookup coordinate to the table's range (SPEC §6.1)."""
    return ca.fmin(ca.fmax(x, float(axis[0])), float(axis[-1]))


@dataclass(frozen=True, eq=False)
class AeroTables:
    """The interpolants of SPEC §5, built once; each maps degrees/nondimensional rates to
    coefficient increments. ``axes`` keeps the breakpoints needed for clipping."""

    basic: Lookup             # (alpha, beta) -> 6
    rudder: Lookup            # (alpha, beta, d_rud<=0) -> 6
    aileron: Lookup           # (alpha, beta, d_ail) -> 6, right aileron
    spoiler: Lookup           # (alpha, beta, d_spo) -> 6, right spoilers
    elevator: Lookup          # (alpha, beta, stab, elev) -> 3 (CX, CZ, Cm)
    flaps: dict               # name -> 6-vector per degree
    gear_down: Lookup         # (alpha) -> 3 (CX, CZ, Cm)
    p: Lookup                 # (alpha, phat) -> 3 (CY, Cl, Cn)
    q: Lookup                 # (alpha, qhat) -> 3 (CX, CZ, Cm)
    r: Lookup                 # (alpha, rhat) -> 3 (CY, Cl, Cn)
    rotary: Lookup            # (alpha, omegahat, beta) -> 6
    damage_bas: tuple         # per case k=1..6: (alpha, beta) -> 6
    damage_scale: tuple       # per case: ((alpha)->6 for p, q, r)
    damage_inc: tuple         # per case: (alpha) -> 3 (CY per unit phat, qhat, rhat)
    axes: dict

    @classmethod
    def load(cls, path=None) -> "AeroTables":
        """Read NASA's database (verified, SPEC §5) and build every interpolant."""
        db = aerodb.load(path)
        b, ail, rud, spo = db["C6_bas"], db["dC6_ail"], db["dC6_rud"], db["dC6_spo"]
        ele, lgr, w = db["dC3_ele"], db["dC3_lgr"], db["dC6_w"]
        p, q, r = db["dC3_p"], db["dC3_q"], db["dC3_r"]
        dmg = db["dC6_damage"]
        a, be = b["alpha"], b["beta"]
        if np.any(db["dC3_sym"]["data"] != 0):  # SPEC §6.2: all zeros in NASA's file
            raise aerodb.AeroDatabaseError("dC3_sym is not all zeros; this build-up assumes NASA's v0.2 file")
        zero_slices = {"dC6_rud": rud["data"][:, :, rud["rud"] == 0], "dC6_ail": ail["data"][:, :, ail["ail"] == 0],
                       "dC6_spo": spo["data"][:, :, spo["spo"] == 0],
                       "dC3_ele": ele["data"][:, :, ele["stab"] == 0][:, :, :, ele["elev"] == 0],
                       "dC3_lgr up": lgr["data"][:, 0], "dC6_w": w["data"][:, w["what"] == 0]}
        for name, sl in zero_slices.items():  # SPEC §5: every increment is zero at zero deflection
            if sl.size == 0 or np.any(sl != 0):
                raise aerodb.AeroDatabaseError(f"{name} is not zero at zero deflection; unexpected database")
        da, db_ = dmg["bas"]["alpha"], dmg["bas"]["beta"]
        return cls(
            basic=interpolant("C6_bas", [a, be], b["data"]),
            rudder=interpolant("dC6_rud", [a, be, rud["rud"]], rud["data"]),
            aileron=interpolant("dC6_ail", [a, be, ail["ail"]], ail["data"]),
            spoiler=interpolant("dC6_spo", [a, be, spo["spo"]], spo["data"]),
            elevator=interpolant("dC3_ele", [a, be, ele["stab"], ele["elev"]], ele["data"]),
            flaps={k: np.asarray(db["flaps"][k], float) for k in ("flaplob", "flaplib", "flaprib", "flaprob")},
            gear_down=interpolant("dC3_lgr", [a], lgr["data"][:, 1, :]),
            p=interpolant("dC3_p", [p["alpha"], p["phat"]], p["data"]),
            q=interpolant("dC3_q", [q["alpha"], q["qhat"]], q["data"]),
            r=interpolant("dC3_r", [r["alpha"], r["rhat"]], r["data"]),
            rotary=interpolant("dC6_w", [w["alpha"], w["what"], w["beta"]], w["data"]),
            damage_bas=tuple(interpolant(f"dmg_bas{k + 1}", [da, db_], dmg["bas"]["data"][:, :, k, :])
                             for k in range(6)),
            damage_scale=tuple(tuple(interpolant(f"dmg_scale{k + 1}{x}", [dmg["ddscale"]["alpha"]],
                                                 dmg["ddscale"]["data"][:, k, j, :])
                                     for j, x in enumerate("pqr")) for k in range(6)),
            damage_inc=tuple(interpolant(f"dmg_inc{k + 1}", [dmg["ddinc"]["alpha"]],
                                         dmg["ddinc"]["data"][:, k, :, 1]) for k in range(6)),
            axes={"p": (p["alpha"], p["phat"]), "q": (q["alpha"], q["qhat"]),
                  "r": (r["alpha"], r["rhat"]), "damage": (da, db_),
                  "ddscale_alpha": dmg["ddscale"]["alpha"]},
        )
