"""Steady-manoeuvre trim of an (impaired) aircraft, single and batched (paper §II.A; SPEC §10).

Any aircraft behind the seam (:class:`models.aircraft.Aircraft`: the GTM T2, the F-16).

Given altitude h, true airspeed V, flight-path angle gamma and turn rate psidot, solve the
six force and moment balances u_dot = v_dot = w_dot = p_dot = q_dot = r_dot = 0 for
alpha, phi, throttle and the free grouped surfaces; beta is an unknown when one surface
group is lost (jammed or zero gain), otherwise beta = 0 and all three groups are free.
theta follows from the rate-of-climb relation and p, q, r from the turn kinematics.
Each converged trim is linearised (8 states, central differences, SPEC §10) and
classified: eigenvalues, stability, controllability with the lost surfaces removed.

    python -m envelope.trim --h-m 6000 --v-mps 50 --gamma-deg -2.5 --psidot-degps -5 \
        --failure rudder-jam:10 --json
    python -m envelope.trim --csv points.csv --out trims.csv
    python -m envelope.trim --aircraft f16 --h-m 0 --v-mps 153 --json
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from models.aircraft import AIRCRAFT, COMMANDS, Aircraft, ControlLayout
from models.aircraft import load as load_aircraft
from models.exit_codes import ExitCode
from models.failures import Failure, FailureError
from models.limits import TRIM_LIMITS
from models.units import DEG

# ----------------------------------------------------------------------------- definitions
STATES8 = ("V", "alpha", "beta", "p", "q", "r", "phi", "theta")
VIOLATION_NAMES = tuple(TRIM_LIMITS)    # the limits every aircraft declares (Aircraft.trim_limits)
# central-difference steps (SPEC §10): V 0.003 m/s; angles and rates 1e-4; surfaces 0.01 deg; throttle 0.001
STEP_X8 = np.array([0.003, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4])
STEP_G = np.array([0.01 * DEG, 0.01 * DEG, 0.01 * DEG, 0.001])
MARGINAL = 0.01          # |Re lambda| below this is marginal [1/s] (SPEC §10, §15.1)
PBH_RTOL = 1e-7          # singular values below this x max|[A B]| count as zero (PBH rank)
TOL = 1e-10              # converged when max |residual| (scaled, 1/s) is below this
REPAIR_ROUNDS = None     # trim_grid's repair: rounds of its flood fill (None: until a round fixes nothing)
CONVERGED, NOT_CONVERGED, LIMITS_VIOLATED = 0, 1, 2
STATUS_NAMES = {CONVERGED: "converged", NOT_CONVERGED: "not converged", LIMITS_VIOLATED: "limits violated"}


class TrimInputError(ValueError):
    """A manoeuvre that cannot be trimmed as asked (NaN, V <= 0, |gamma| >= 90 deg, ...)."""


@dataclass(frozen=True)
class Manoeuvre:
    """A steady manoeuvre: h [m], V true airspeed [m/s], gamma [rad], psidot [rad/s] (> 0 right)."""

    h: float
    V: float
    gamma: float
    psidot: float

    def __post_init__(self):
        check_manoeuvres(self.h, self.V, self.gamma, self.psidot)


def check_manoeuvres(h, V, gamma, psidot) -> None:
    """Reject inputs that would give a silent wrong number."""
    for name, x in (("h", h), ("V", V), ("gamma", gamma), ("psidot", psidot)):
        x = np.asarray(x, float)
        if not np.all(np.isfinite(x)):
            raise TrimInputError(f"{name} contains NaN or infinity; give finite SI values")
    if np.any(np.asarray(V) <= 0):
        raise TrimInputError("airspeed V must be > 0 m/s")
    if np.any(np.abs(np.asarray(gamma)) >= math.pi / 2):
        raise TrimInputError("|gamma| must be below 90 deg (pi/2 rad): a steady manoeuvre cannot be vertical")
    if np.any(np.asarray(h) < -500) or np.any(np.asarray(h) > 11000):
        raise TrimInputError("altitude h must lie in the troposphere model's range, -500 .. 11000 m (SPEC §8)")


@dataclass(frozen=True)
class Structure:
    """Which unknowns a failure leaves (SPEC §10): six of alpha, beta, phi, throttle and the free groups."""

    failure: Failure
    free_groups: tuple[str, ...]
    unknowns: tuple[str, ...]

    @classmethod
    def of(cls, failure: Failure, layout: ControlLayout) -> "Structure":
        lost = set(failure.jammed) | set(failure.zero_gain)
        free = tuple(g for g, segs in layout.groups.items() if any(s not in lost for s, _ in segs))
        if len(free) < 2:
            raise FailureError(f"failure {failure.label} leaves {len(free)} of 3 surface groups; "
                               "the six-equation trim needs at least two")
        unknowns = ("alpha", "phi", "throttle") + free + (("beta",) if len(free) == 2 else ())
        return cls(failure, free, unknowns)

    @property
    def key(self):
        return (self.failure.damage_case, tuple(s for s, _ in self.failure.jams), self.free_groups)

    @property
    def inputs(self) -> tuple[str, ...]:
        """Inputs of the linearised model: free groups and throttle (lost surfaces removed)."""
        return self.free_groups + ("throttle",)


def theta_from_gamma(alpha, beta, phi, gamma):
    """Rate-of-climb relation solved for theta (SPEC §10; paper eq. 12):
    tan theta = (a b + sin g sqrt(a^2 - sin^2 g + b^2)) / (a^2 - sin^2 g),
    a = cos a cos b, b = sin phi sin beta + cos phi sin alpha cos beta."""
    a = ca.cos(alpha) * ca.cos(beta)
    b = ca.sin(phi) * ca.sin(beta) + ca.cos(phi) * ca.sin(alpha) * ca.cos(beta)
    sg = ca.sin(gamma)
    return ca.atan2(a * b + sg * ca.sqrt(a**2 - sg**2 + b**2), a**2 - sg**2)


def turn_rates(psidot, phi, theta):
    """Body rates of a steady turn: p = -psidot sin theta, q = psidot cos theta sin phi,
    r = psidot cos theta cos phi (SPEC §10)."""
    return (-psidot * ca.sin(theta), psidot * ca.cos(theta) * ca.sin(phi), psidot * ca.cos(theta) * ca.cos(phi))


# ----------------------------------------------------------------------------- compiled problem
def _compile(f: ca.Function, jit: bool) -> ca.Function:
    """Common-subexpression elimination, then JIT compilation to C where a compiler exists
    (the CasADi VM otherwise: same results, slower)."""
    f = ca.Function(f.name(), f.sx_in(), ca.cse(f.call(f.sx_in())), f.name_in(), f.name_out())
    if not jit:
        return f
    workdir = tempfile.mkdtemp(prefix="mfeplan-jit-")
    try:
        opts = {"flags": ["-O2"], "verbose": False, "directory": workdir + os.sep, "cleanup": False}
        fj = ca.Function(f.name(), f.sx_in(), f.call(f.sx_in()), f.name_in(), f.name_out(),
                         {"jit": True, "compiler": "shell", "jit_options": opts, "jit_cleanup": False})
        fj(*[np.zeros(f.size_in(i)) for i in range(f.n_in())])
        return fj
    except Exception as exc:  # no C compiler: same results, slower
        print(f"warning: CasADi JIT unavailable ({exc}); using the CasADi VM", file=sys.stderr)
        return f
    finally:                  # the library is loaded by now: we, not CasADi, remove the build files
        shutil.rmtree(workdir, ignore_errors=True)


def _blocks(J: np.ndarray, n: int) -> np.ndarray:
    """6 x 6n horizontally stacked Jacobians -> n x 6 x 6."""
    return J.reshape(6, n, 6).transpose(1, 0, 2)


CHUNK = 4096  # the largest mapped batch; bigger batches are evaluated chunk by chunk


def _bucket(n: int) -> int:
    """Smallest size >= n on the ladder 1..8, 16, 32, ..., CHUNK (few mapped Functions)."""
    return n if n <= 8 else min(CHUNK, 1 << (n - 1).bit_length())


class TrimProblem:
    """The trim equations of one failure structure, compiled once; jam angles are parameters.

    Functions (all SX, JIT-compiled when possible):
      residual(z, p) -> r        r = [V_dot/g, alpha_dot, beta_dot, p_dot, q_dot, r_dot] [1/s]
      newton(z, p) -> (r, dr/dz)
      point(z, p) -> (x8, g)     the trimmed 8-state vector and grouped commands
      f8(x8, g, pj) -> x8_dot    the 8-state model [V, alpha, beta, p, q, r, phi, theta]
      linearise(x8, g, pj) -> (A 8x8, B 8x4)   its central-difference Jacobians (SPEC §10)
    with p = [h, V, gamma, psidot, jam angles...].
    """

    def __init__(self, model: Aircraft, structure: Structure, jit: bool = True, threads: int = 2):
        self.model, self.structure, self.threads = model, structure, threads
        n_jam = len(structure.failure.jams)
        z, p = ca.SX.sym("z", 6), ca.SX.sym("p", 4 + n_jam)
        h, V, gamma, psidot, jams = p[0], p[1], p[2], p[3], p[4:]
        get = dict(zip(structure.unknowns, ca.vertsplit(z)))
        alpha, phi, beta = get["alpha"], get["phi"], get.get("beta", ca.SX(0))
        g = ca.vertcat(*[get.get(c, ca.SX(0)) for c in COMMANDS])
        theta = theta_from_gamma(alpha, beta, phi, gamma)
        pr, qr, rr = turn_rates(psidot, phi, theta)
        x8 = ca.vertcat(V, alpha, beta, pr, qr, rr, phi, theta)
        fail = structure.failure
        xd = model.reduced_expr(x8, model.layout.vector(g, jams, fail.jams), h)
        r = ca.vertcat(xd[0] / model.gravity, xd[1:6])
        self.residual = _compile(ca.Function("trim_r", [z, p], [r], ["z", "p"], ["r"]), jit)
        self.newton = _compile(ca.Function("trim_rj", [z, p], [r, ca.jacobian(r, z)], ["z", "p"], ["r", "J"]), jit)
        self.point = ca.Function("trim_point", [z, p], [x8, g], ["z", "p"], ["x8", "g"])
        xs, gs, pj = ca.SX.sym("x8", 8), ca.SX.sym("g", 4), ca.SX.sym("pj", 1 + n_jam)
        f8 = model.reduced_expr(xs, model.layout.vector(gs, pj[1:], fail.jams), pj[0])
        self.f8 = ca.Function("trim_f8", [xs, gs, pj], [f8], ["x8", "g", "pj"], ["x8dot"])
        # central differences (SPEC §10 steps) in one Function: the 24 perturbed evaluations
        # share every subexpression that a perturbation leaves unchanged (ca.cse)
        cols = [(self.f8(xs + d, gs, pj) - self.f8(xs - d, gs, pj)) / (2 * d[j])
                for j, d in enumerate(np.diag(STEP_X8))]
        cols_b = [(self.f8(xs, gs + d, pj) - self.f8(xs, gs - d, pj)) / (2 * d[j])
                  for j, d in enumerate(np.diag(STEP_G))]
        self.linearise = _compile(ca.Function("trim_lin", [xs, gs, pj], [ca.horzcat(*cols), ca.horzcat(*cols_b)],
                                              ["x8", "g", "pj"], ["A", "B"]), jit)
        self._maps: dict = {}

    def mapped(self, name: str, n: int) -> ca.Function:
        """``Function.map(n, "thread", threads)`` of one of the Functions, built once per size."""
        key = (name, n)
        if key not in self._maps:
            f = getattr(self, name)
            self._maps[key] = f if n == 1 else f.map(n, "thread", self.threads) if self.threads > 1 else f.map(n)
        return self._maps[key]

    def eval(self, name: str, *args) -> list[np.ndarray]:
        """Evaluate a Function on columns; batches are padded to a few sizes so that the
        mapped Functions are built once, not per batch size."""
        n = args[0].shape[1]
        if n > CHUNK:
            parts = [self.eval(name, *[a[:, i:i + CHUNK] for a in args]) for i in range(0, n, CHUNK)]
            return [np.concatenate(p, axis=1) for p in zip(*parts)]
        size = _bucket(n)
        if size != n:
            args = [np.concatenate([a, np.repeat(a[:, -1:], size - n, axis=1)], axis=1) for a in args]
        out = self.mapped(name, size)(*args)
        out = out if isinstance(out, tuple) else (out,)
        return [o.full()[:, : n * (o.shape[1] // size)] for o in out]


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class TrimResult:
    """One trimmed steady manoeuvre, SI. Grouped surfaces: the command of the free segments,
    or the jam value for a fully jammed group."""

    failure: str
    h: float
    V: float
    gamma: float
    psidot: float
    alpha: float
    beta: float
    phi: float
    theta: float
    p: float
    q: float
    r: float
    throttle: float
    elevator: float
    aileron: float
    rudder: float
    residual: float
    status: int
    violations: tuple[str, ...]
    eigenvalues: tuple[complex, ...]
    stable: bool
    marginal: bool
    controllable: bool
    controllability_rank: int
    iterations: int
    unknowns: tuple[float, ...] = field(repr=False, default=())

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status]

    def to_json_dict(self) -> dict:
        """The CLI face: degrees, deg/s and the throttle fraction (units in the names)."""
        d = {f"{k}_deg": getattr(self, k) / DEG for k in ("alpha", "beta", "phi", "theta")}
        d.update({f"{k}_degps": getattr(self, k) / DEG for k in ("p", "q", "r")})
        d["throttle"] = self.throttle
        d.update({f"{k}_deg": getattr(self, k) / DEG for k in ("elevator", "aileron", "rudder")})
        d.update(residual=self.residual, status=self.status_name, violations=list(self.violations),
                 stable=self.stable, marginal=self.marginal, controllable=self.controllable,
                 controllability_rank=self.controllability_rank,
                 eigenvalues=[[z.real, z.imag] for z in self.eigenvalues if np.isfinite(z)],
                 h_m=self.h, V_mps=self.V, gamma_deg=self.gamma / DEG, psidot_degps=self.psidot / DEG,
                 failure=self.failure)
        # strict JSON: a quantity that does not exist (not converged) is null, never NaN
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


@dataclass(frozen=True)
class TrimBatch:
    """Arrays over N manoeuvres (SI). ``eigenvalues`` is N x 8 complex (NaN where not converged)."""

    failure: str
    h: np.ndarray
    V: np.ndarray
    gamma: np.ndarray
    psidot: np.ndarray
    x8: np.ndarray            # N x 8 [V, alpha, beta, p, q, r, phi, theta]
    g: np.ndarray             # N x 4 [elevator, aileron, rudder (grouped), throttle]
    z: np.ndarray             # N x 6 unknowns
    residual: np.ndarray
    status: np.ndarray
    violations: np.ndarray    # N x len(VIOLATION_NAMES) bool
    eigenvalues: np.ndarray
    stable: np.ndarray
    marginal: np.ndarray
    controllable: np.ndarray
    controllability_rank: np.ndarray
    iterations: np.ndarray

    def __len__(self):
        return len(self.h)

    def result(self, i: int) -> TrimResult:
        x, g = self.x8[i], self.g[i]
        return TrimResult(
            failure=self.failure, h=float(self.h[i]), V=float(self.V[i]), gamma=float(self.gamma[i]),
            psidot=float(self.psidot[i]), alpha=x[1], beta=x[2], phi=x[6], theta=x[7], p=x[3], q=x[4], r=x[5],
            throttle=g[3], elevator=g[0], aileron=g[1], rudder=g[2], residual=float(self.residual[i]),
            status=int(self.status[i]),
            violations=tuple(n for n, v in zip(VIOLATION_NAMES, self.violations[i]) if v),
            eigenvalues=tuple(complex(e) for e in self.eigenvalues[i]), stable=bool(self.stable[i]),
            marginal=bool(self.marginal[i]), controllable=bool(self.controllable[i]),
            controllability_rank=int(self.controllability_rank[i]), iterations=int(self.iterations[i]),
            unknowns=tuple(float(v) for v in self.z[i]))


# ----------------------------------------------------------------------------- the solver
class Trimmer:
    """Trims one failure: single points, batches and whole grids by continuation.

    Built once (the trim equations are compiled on construction) and reused.
    """

    def __init__(self, aircraft: Aircraft, failure: Failure | str = "none", jit: bool = True,
                 problem: TrimProblem | None = None, threads: int = 2):
        if not isinstance(aircraft, Aircraft):
            raise TypeError(f"Trimmer needs an aircraft (models.aircraft.Aircraft), not {type(aircraft).__name__}; "
                            "load one with models.aircraft.load('gtm') or load('f16')")
        self.failure = Failure.parse(failure, aircraft.failures) if isinstance(failure, str) else failure
        self.aircraft = aircraft.with_damage(self.failure.damage_case)
        self.structure = Structure.of(self.failure, aircraft.layout)
        if problem is not None and problem.structure.key != self.structure.key:
            raise ValueError("problem was built for another failure structure")
        self.problem = problem or TrimProblem(self.aircraft, self.structure, jit, threads)
        self._jam = np.array([v for _, v in self.failure.jams], float)

    def with_failure(self, failure: Failure | str) -> "Trimmer":
        """A trimmer for another failure of the same structure (e.g. another jam angle), sharing
        the compiled problem."""
        f = Failure.parse(failure, self.aircraft.failures) if isinstance(failure, str) else failure
        s = Structure.of(f, self.aircraft.layout)
        problem = self.problem if s.key == self.structure.key else None
        return Trimmer(self.aircraft, f, problem=problem)

    # -- parameters and guesses
    def _params(self, h, V, gamma, psidot) -> np.ndarray:
        n = len(h)
        return np.vstack([h, V, gamma, psidot] + [np.full(n, j) for j in self._jam])

    def cold_guess(self, h, V, gamma, psidot) -> np.ndarray:
        """A guess from coordinated-turn and lift estimates (no prior trim)."""
        from models.atmosphere import atmosphere    # a standard atmosphere: a guess needs no more

        ac = self.aircraft
        rho = np.asarray(atmosphere(ca.DM(h).T).rho).ravel()
        phi = np.clip(np.arctan(V * psidot / ac.gravity), -1.2, 1.2)
        cl = ac.mass * ac.gravity / np.cos(phi) / (0.5 * rho * V**2 * ac.wing_area)
        alpha = np.clip((cl - 0.2) / (5.0), -0.05, 0.25)       # CL ~ 0.2 + 5 alpha: a coarse lift curve
        guess = {"alpha": alpha, "phi": phi, "throttle": np.full_like(h, 0.4), "elevator": np.zeros_like(h),
                 "aileron": np.zeros_like(h), "rudder": np.zeros_like(h), "beta": np.zeros_like(h)}
        # a jammed rudder flies with sideslip of about its jam angle (SPEC §10: beta free); another
        # lost group (the ailerons, the elevator) leaves beta an unknown near 0
        if self.failure.jams and "beta" in self.structure.unknowns and "rudder" not in self.structure.free_groups:
            guess["beta"] = np.full_like(h, 0.8 * self.failure.jams[0][1])
        return np.vstack([guess[u] for u in self.structure.unknowns])

    # -- batched Newton / Broyden
    def solve(self, P: np.ndarray, Z0: np.ndarray, J0: np.ndarray | None = None, max_iter: int = 40):
        """Batched root finding on columns of P, Z0 (6 x N).

        Newton with the exact AD Jacobian where no Jacobian is given, Broyden updates of a
        neighbour's Jacobian otherwise (continuation); a fresh exact Jacobian whenever the
        residual fails to halve. Steps are clipped to 0.2 rad / 0.2 throttle and halved (up
        to three times) where they do not reduce max |r|; where no halving helps the full
        step is taken anyway (non-monotone: crossing a stall branch or a table kink can
        raise |r| for one step). The best iterate is kept; a point whose best has not
        improved for four iterations is abandoned (outside the trimmable region).
        Returns (Z, R, J, iterations): the best iterates and their residuals (6 x N).
        """
        pb = self.problem
        Z = Z0.copy()
        n = Z.shape[1]
        if J0 is None:
            R, J = pb.eval("newton", Z, P)
            J = _blocks(J, n)
        else:
            (R,) = pb.eval("residual", Z, P)
            J = J0.copy()

        def inf_norm(r):
            nr = np.abs(r).max(axis=0)
            nr[~np.isfinite(nr)] = np.inf
            return nr

        its = np.zeros(n, int)
        norm = inf_norm(R)
        Zb, Rb, best = Z.copy(), R.copy(), norm.copy()
        best_it = np.zeros(n, int)          # iteration of the last improvement of the best
        alive = np.ones(n, bool)
        for it in range(max_iter):
            act = np.flatnonzero(alive & (best > TOL))
            if act.size == 0:
                break
            Ja, Ra = J[act], R[:, act].T
            ok = np.isfinite(Ja).all(axis=(1, 2)) & np.isfinite(Ra).all(axis=1)
            Ja[~ok], Ra[~ok] = np.eye(6), 0.0
            try:
                dz = -np.linalg.solve(Ja, Ra[..., None])[..., 0]
            except np.linalg.LinAlgError:  # a singular Jacobian in the batch: least squares
                dz = -np.einsum("nij,nj->ni", np.linalg.pinv(Ja), Ra)
            dz /= np.maximum(1.0, np.abs(dz).max(axis=1) / 0.2)[:, None]
            Zn = Z[:, act] + dz.T
            (Rn,) = pb.eval("residual", Zn, P[:, act])
            nn = inf_norm(Rn)
            full = (dz.copy(), Zn.copy(), Rn.copy(), nn.copy())
            for _ in range(3):   # backtracking
                bad = np.flatnonzero(~(nn < norm[act]))
                if bad.size == 0:
                    break
                dz[bad] *= 0.5
                Zt = Z[:, act[bad]] + dz[bad].T
                (Rt,) = pb.eval("residual", Zt, P[:, act[bad]])
                Zn[:, bad], Rn[:, bad], nn[bad] = Zt, Rt, inf_norm(Rt)
            worse = np.flatnonzero(~(nn < norm[act]) & np.isfinite(full[3]))
            dz[worse], Zn[:, worse], Rn[:, worse], nn[worse] = (full[0][worse], full[1][:, worse],
                                                                full[2][:, worse], full[3][worse])
            its[act] += 1
            # Broyden's good update: J += (dr - J dz) dz^T / dz^T dz
            dr = (Rn - R[:, act]).T
            denom = np.einsum("ij,ij->i", dz, dz)
            upd = (dr - np.einsum("nij,nj->ni", Ja, dz)) / np.maximum(denom, 1e-300)[:, None]
            upd[~(denom > 0) | ~np.isfinite(upd).all(axis=1)] = 0.0
            J[act] = Ja + upd[:, :, None] * dz[:, None, :]
            take = np.isfinite(nn)
            slow = act[~(nn < 0.5 * norm[act] + TOL)]
            Z[:, act[take]], R[:, act[take]], norm[act[take]] = Zn[:, take], Rn[:, take], nn[take]
            improved = nn < best[act]
            acc = act[improved]
            Zb[:, acc], Rb[:, acc], best[acc], best_it[acc] = Zn[:, improved], Rn[:, improved], nn[improved], it
            alive &= ~((it - best_it >= 4) | ((it >= 12) & (best > 1e-3)))
            # where the residual did not halve, restart from an exact Jacobian
            slow = slow[(best[slow] > TOL) & alive[slow]]
            if slow.size:
                Rs, Js = pb.eval("newton", Z[:, slow], P[:, slow])
                J[slow], R[:, slow] = _blocks(Js, slow.size), Rs
                norm[slow] = inf_norm(Rs)
        return Zb, Rb, J, its

    # -- classification
    def classify(self, X8: np.ndarray, G: np.ndarray, h: np.ndarray):
        """Central-difference linearisation of the 8-state model at each trim (SPEC §10), its
        eigenvalues, stability and PBH controllability with the lost surfaces removed.

        Returns (eigenvalues N x 8, stable, marginal, controllable, rank).
        """
        n = X8.shape[1]
        inputs = [COMMANDS.index(c) for c in self.structure.inputs]
        PJ = np.vstack([h] + [np.full(n, v) for v in self._jam])
        A, B = self.problem.eval("linearise", X8, G, PJ)
        A = A.reshape(8, n, 8).transpose(1, 0, 2)
        B = B.reshape(8, n, 4).transpose(1, 0, 2)[:, :, inputs]
        return linear_analysis(A, B, X8[0])


    def _finish(self, h, V, gamma, psidot, Z, R, its) -> TrimBatch:
        """Assemble states, grouped controls, limits, status and the linear analysis."""
        P = self._params(h, V, gamma, psidot)
        n = len(h)
        X8, G = self.problem.eval("point", Z, P)
        for k, name in enumerate(COMMANDS[:3]):      # a lost group reports its jam value
            if name not in self.structure.free_groups:
                jams = self.failure.jammed
                segs = self.aircraft.layout.groups[name]
                seg, sign = next((s, sg) for s, sg in segs if s in jams) if any(
                    s in jams for s, _ in segs) else (None, 1)
                G[k] = sign * jams[seg] if seg else 0.0
        norm = np.abs(R).max(axis=0)
        conv = np.isfinite(norm) & (norm <= TOL)
        vals = {"elevator": G[0], "aileron": G[1], "rudder": G[2], "phi": X8[6], "alpha": X8[1],
                "gamma": gamma, "throttle": G[3]}
        viol = np.zeros((n, len(VIOLATION_NAMES)), bool)
        for j, name in enumerate(VIOLATION_NAMES):
            lo, hi = self.aircraft.trim_limits[name]
            viol[:, j] = conv & ((vals[name] < lo - 1e-9) | (vals[name] > hi + 1e-9))   # 1e-9: round-off
        status = np.where(~conv, NOT_CONVERGED, np.where(viol.any(axis=1), LIMITS_VIOLATED, CONVERGED))
        eig = np.full((n, 8), np.nan + 0j)
        stable, marginal, ctrb = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
        rank = np.zeros(n, int)
        idx = np.flatnonzero(conv)
        if idx.size:
            e, s, mg, c, rk = self.classify(X8[:, idx], G[:, idx], h[idx])
            eig[idx], stable[idx], marginal[idx], ctrb[idx], rank[idx] = e, s, mg, c, rk
        nanify = ~conv
        X8, G, Zc = X8.T.copy(), G.T.copy(), Z.T.copy()
        X8[nanify], G[nanify] = np.nan, np.nan
        return TrimBatch(self.failure.label, h, V, gamma, psidot, X8, G, Zc, norm, status, viol, eig,
                         stable, marginal, ctrb, rank, its)


    def trim_points(self, h, V, gamma, psidot, guess: np.ndarray | None = None,
                    max_iter: int = 60) -> TrimBatch:
        """Trim N independent manoeuvres (SI arrays, broadcast) from a cold guess (or ``guess``,
        6 x N unknowns), exact-Jacobian Newton, all points in one batch."""
        h, V, gamma, psidot = _as_arrays(h, V, gamma, psidot)
        check_manoeuvres(h, V, gamma, psidot)
        P = self._params(h, V, gamma, psidot)
        Z0 = self.cold_guess(h, V, gamma, psidot) if guess is None else np.asarray(guess, float).reshape(6, -1)
        Z, R, _, its = self.solve(P, Z0, max_iter=max_iter)
        return self._finish(h, V, gamma, psidot, Z, R, its)


    def trim(self, h: float, V: float, gamma: float, psidot: float,
             guess: TrimResult | None = None) -> TrimResult:
        """Trim one manoeuvre (SI); ``guess`` (a nearby TrimResult) makes it a fast re-trim."""
        z0 = None if guess is None or not guess.unknowns else np.array(guess.unknowns)[:, None]
        return self.trim_points(h, V, gamma, psidot, guess=z0).result(0)


    def trim_grid(self, h, V, gamma, psidot, progress=None) -> TrimBatch:
        """Trim the full grid h x gamma x psidot x V (1-D SI arrays) by continuation.

        Anchor: the V nearest the median and the psidot nearest 0, solved cold for every
        (h, gamma); then marched along psidot and then along V, each step warm-started from
        the last converged neighbour with its Jacobian (Broyden updates); finally, points that
        failed are retried from converged grid neighbours, round after round from the points the
        last round fixed (a flood fill), until no more converge. Points are returned flattened
        in C order over (h, gamma, psidot, V).
        """
        hs, gs, ps, vs = (np.atleast_1d(np.asarray(a, float)) for a in (h, gamma, psidot, V))
        H, Gm, Ps, Vs = np.meshgrid(hs, gs, ps, vs, indexing="ij")
        check_manoeuvres(H, Vs, Gm, Ps)
        shape = H.shape
        nh, ng, npsi, nv = shape
        P = self._params(H.ravel(), Vs.ravel(), Gm.ravel(), Ps.ravel()).reshape(-1, *shape)
        Z = np.full((6,) + shape, np.nan)
        R = np.full((6,) + shape, np.inf)
        J = np.zeros(shape + (6, 6))
        its = np.zeros(shape, int)
        iv0 = int(np.argmin(np.abs(vs - np.median(vs))))
        ip0 = int(np.argmin(np.abs(ps)))

        def run(sel, Z0, J0):
            Pi = P[(slice(None),) + sel].reshape(P.shape[0], -1)
            z, r, j, it = self.solve(Pi, Z0.reshape(6, -1), None if J0 is None else J0.reshape(-1, 6, 6))
            sub = (slice(None),) + sel
            Z[sub] = z.reshape(Z[sub].shape)
            R[sub] = r.reshape(R[sub].shape)
            J[sel] = j.reshape(J[sel].shape)
            its[sel] += it.reshape(its[sel].shape)
            if progress is not None:
                progress(int(np.prod(its[sel].shape)))

        def ok(sel):
            return np.abs(R[(slice(None),) + sel]).max(axis=0) <= TOL

        # anchor column, cold
        sel = (slice(None), slice(None), ip0, iv0)
        Pa = P[(slice(None),) + sel].reshape(P.shape[0], -1)
        run(sel, self.cold_guess(Pa[0], Pa[1], Pa[2], Pa[3]), None)
        # march psidot at the anchor speed, then V everywhere
        for ip_range in (range(ip0 + 1, npsi), range(ip0 - 1, -1, -1)):
            seed_z, seed_j = Z[:, :, :, ip0, iv0].copy(), J[:, :, ip0, iv0].copy()
            for ip in ip_range:
                run((slice(None), slice(None), ip, iv0), seed_z, seed_j)
                good = ok((slice(None), slice(None), ip, iv0))
                seed_z[:, good], seed_j[good] = Z[:, :, :, ip, iv0][:, good], J[:, :, ip, iv0][good]
        for iv_range in (range(iv0 + 1, nv), range(iv0 - 1, -1, -1)):
            seed_z, seed_j = Z[..., iv0].copy(), J[:, :, :, iv0].copy()
            for iv in iv_range:
                run((slice(None), slice(None), slice(None), iv), seed_z, seed_j)
                good = ok((slice(None), slice(None), slice(None), iv))
                seed_z[:, good], seed_j[good] = Z[..., iv][:, good], J[:, :, :, iv][good]
        # repair, a flood fill: failed points from converged neighbours in psidot or V, round after
        # round from the points the last round fixed, until a round fixes none. (Three rounds from
        # every converged point, as before, left whole regions unconverged where a march broke
        # early: false holes that split a slice's envelope into islands.) Each point is retried
        # only from a neighbour that converged in the previous round, so the cost stays about
        # four trims per point fixed.
        fresh = np.abs(R).max(axis=0) <= TOL                 # round 1: from every converged point
        for _ in range(npsi + nv if REPAIR_ROUNDS is None else REPAIR_ROUNDS):
            conv = np.abs(R).max(axis=0) <= TOL
            before = conv.copy()
            fixed = 0
            for axis in (2, 3):
                for step in (1, -1):
                    nb_conv = np.roll(fresh, step, axis=axis)
                    edge = [slice(None)] * 4
                    edge[axis] = 0 if step == 1 else -1
                    nb_conv[tuple(edge)] = False
                    todo = np.flatnonzero((~conv & nb_conv).ravel())
                    if todo.size == 0:
                        continue
                    nb = np.unravel_index(todo, shape)
                    src = list(nb)
                    src[axis] = src[axis] - step
                    z0 = Z.reshape(6, -1)[:, np.ravel_multi_index(src, shape)]
                    Pi = P.reshape(P.shape[0], -1)[:, todo]
                    z, r, _, it = self.solve(Pi, z0)
                    good = np.abs(r).max(axis=0) <= TOL
                    Zf, Rf = Z.reshape(6, -1), R.reshape(6, -1)
                    Zf[:, todo[good]], Rf[:, todo[good]] = z[:, good], r[:, good]
                    its.reshape(-1)[todo] += it
                    conv = np.abs(R).max(axis=0) <= TOL
                    fixed += int(good.sum())
            if fixed == 0:
                break
            fresh = conv & ~before
        Zf = np.where(np.isfinite(Z), Z, 0.0).reshape(6, -1)
        batch = self._finish(H.ravel(), Vs.ravel(), Gm.ravel(), Ps.ravel(), Zf, R.reshape(6, -1), its.ravel())
        return batch


def _as_arrays(*xs):
    arrs = np.broadcast_arrays(*[np.atleast_1d(np.asarray(x, float)) for x in xs])
    return [a.ravel().copy() for a in arrs]


def linear_analysis(A: np.ndarray, B: np.ndarray, V: np.ndarray):
    """Eigenvalues, stability and controllability of N linear models (N x 8 x 8, N x 8 x m).

    stable: every Re lambda < MARGINAL (marginal roots, |Re| < MARGINAL, count as stable and
    are flagged). Controllability by the PBH (Popov-Belevitch-Hautus) eigenvector test on the
    V-normalised model: a mode lambda is uncontrollable iff a left eigenvector w (w^T A =
    lambda w^T) has w^T B = 0; rank = n - number of uncontrollable modes. Points with nearly
    repeated eigenvalues use the rank test of [A - lambda I, B] instead (:func:`_pbh_rank`).
    """
    n = A.shape[1]
    A, B = A.copy(), B.copy()
    A[:, 0, :] /= V[:, None]          # V normalised by the trim speed: all states O(1)
    A[:, :, 0] *= V[:, None]
    B[:, 0, :] /= V[:, None]
    finite = np.isfinite(A).all(axis=(1, 2)) & np.isfinite(B).all(axis=(1, 2))
    A[~finite], B[~finite] = 0.0, 0.0
    lam, W = np.linalg.eig(A.transpose(0, 2, 1))          # columns of W: left eigenvectors of A
    scale = np.maximum(1.0, np.abs(np.concatenate([A, B], axis=2)).max(axis=(1, 2)))
    wb = np.linalg.norm(np.einsum("nik,nij->nkj", W, B), axis=2) / np.linalg.norm(W, axis=1)
    uncontrollable = wb < PBH_RTOL * scale[:, None]
    rank = n - uncontrollable.sum(axis=1)
    gap = np.where(np.eye(n, dtype=bool), np.inf, np.abs(lam[:, :, None] - lam[:, None, :]))
    repeated = (gap < 1e-6 * np.maximum(1.0, np.abs(lam))[:, :, None]).any(axis=(1, 2)) & finite
    if repeated.any():
        rank[repeated] = _pbh_rank(A[repeated], B[repeated], lam[repeated], scale[repeated])
    lam = np.where(finite[:, None], lam, np.nan)
    re = lam.real
    stable = finite & (np.nanmax(re, axis=1) < MARGINAL)
    marginal = finite & (np.abs(re) < MARGINAL).any(axis=1)
    rank = np.where(finite, rank, 0)
    return lam, stable, marginal, finite & (rank == n), rank


def _pbh_rank(A, B, lam, scale):
    """Controllability-matrix rank by the PBH rank test: n - sum over distinct eigenvalues of
    (n - rank [A - lambda I, B]), the rank from the eigenvalues (sigma^2) of M M^H."""
    n = A.shape[1]
    rank = np.full(A.shape[0], n)
    for i in range(A.shape[0]):
        distinct = []
        for z in lam[i]:
            if all(abs(z - w) > 1e-6 * max(1.0, abs(z)) for w in distinct):
                distinct.append(z)
        for z in distinct:
            M = np.hstack([A[i] - z * np.eye(n), B[i]])
            s = np.linalg.svd(M, compute_uv=False)
            rank[i] -= n - int((s > PBH_RTOL * scale[i]).sum())
    return rank


# ----------------------------------------------------------------------------- command line
def _cli_rows(batch: TrimBatch) -> list[dict]:
    return [batch.result(i).to_json_dict() for i in range(len(batch))]


def _print_human(d: dict) -> None:
    print(f"{d['failure']}: h {d['h_m']:.1f} m, V {d['V_mps']:.2f} m/s, gamma {d['gamma_deg']:.2f} deg, "
          f"psidot {d['psidot_degps']:.2f} deg/s -> {d['status']} (residual {d['residual']:.1e})")
    for k in ("alpha_deg", "beta_deg", "phi_deg", "theta_deg", "p_degps", "q_degps", "r_degps", "throttle",
              "elevator_deg", "aileron_deg", "rudder_deg"):
        print(f"  {k:<14}{d[k]:>12.5f}")
    print(f"  violations    {', '.join(d['violations']) or 'none'}")
    print(f"  stable {d['stable']} (marginal {d['marginal']}), controllable {d['controllable']} "
          f"(rank {d['controllability_rank']})")
    print("  eigenvalues   " + ", ".join(f"{re:.4f}{im:+.4f}j" for re, im in d["eigenvalues"]))


CSV_COLUMNS = ("h_m", "V_mps", "gamma_deg", "psidot_degps", "failure")


def _read_csv(src: str):
    """The rows of a trim CSV as text (nothing converted yet), or one clear error."""
    import pandas as pd

    try:
        df = pd.read_csv(src, dtype=str, keep_default_na=False, encoding="utf-8")
    except FileNotFoundError:
        raise TrimInputError(f"{src} not found") from None
    except IsADirectoryError:
        raise TrimInputError(f"{src} is a directory; give a CSV file") from None
    except pd.errors.EmptyDataError:
        raise TrimInputError(f"{src} is empty; it needs a header row {','.join(CSV_COLUMNS)} and one row per "
                             "trim") from None
    except (UnicodeDecodeError, pd.errors.ParserError) as exc:
        raise TrimInputError(f"{src} is not a readable UTF-8 CSV file ({type(exc).__name__})") from None
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in CSV_COLUMNS if c not in df.columns]
    if missing:
        raise TrimInputError(f"{src} lacks columns {missing}; it needs {list(CSV_COLUMNS)}")
    return df


def _parse_row(row, catalogue=None) -> tuple[tuple[float, float, float, float], Failure]:
    """One CSV row to SI values and its failure; TrimInputError or FailureError names the cell."""
    vals = []
    for c in CSV_COLUMNS[:4]:
        try:
            vals.append(float(row[c]))
        except (TypeError, ValueError):
            raise TrimInputError(f"{c} = {row[c]!r} is not a number") from None
    h, V, g, p = vals[0], vals[1], vals[2] * DEG, vals[3] * DEG
    check_manoeuvres(h, V, g, p)
    return (h, V, g, p), Failure.parse(str(row["failure"]).strip(), catalogue)


def _trim_csv(aircraft: Aircraft, src: str, out: str) -> int:
    """Trim every good row of ``src``; a bad row is kept in the output as ``rejected`` with its
    reason, named on stderr with its line number, and the exit code is 1."""
    import pandas as pd

    df = _read_csv(src)
    rows: list[dict | None] = [None] * len(df)
    good: dict[str, list[tuple[int, tuple]]] = {}
    failures: dict[str, Failure] = {}
    bad = []
    for i, row in enumerate(df.to_dict("records")):
        try:
            vals, f = _parse_row(row, aircraft.failures)
        except (TrimInputError, FailureError) as exc:
            line = i + 2                                   # the header is line 1
            bad.append(f"line {line}: {exc}")
            rows[i] = {**{c: row[c] for c in CSV_COLUMNS}, "status": "rejected", "error": str(exc)}
            continue
        failures[f.label] = f
        good.setdefault(f.label, []).append((i, vals))
    trimmers: dict = {}
    for label, items in good.items():
        f = failures[label]
        s = Structure.of(f, aircraft.layout)
        base = trimmers.get(s.key)
        tr = base.with_failure(f) if base is not None else Trimmer(aircraft, f)
        trimmers.setdefault(s.key, tr)
        h, V, g, p = (np.array(x) for x in zip(*(v for _, v in items)))
        b = tr.trim_points(h, V, g, p)
        for (i, _), d in zip(items, _cli_rows(b)):
            rows[i] = {**d, "error": ""}
    table = pd.DataFrame([{k: (json.dumps(v) if isinstance(v, list) else v) for k, v in d.items()} for d in rows])
    table.to_csv(out, index=False)
    n_conv = int((~table.status.isin(["not converged", "rejected"])).sum()) if len(table) else 0
    print(f"trimmed {len(rows) - len(bad)} rows ({n_conv} converged), rejected {len(bad)} -> {out}")
    for msg in bad:
        print(f"error: {src} {msg}", file=sys.stderr)
    return ExitCode.BAD_INPUT if bad else ExitCode.OK


def main(argv: list[str] | None = None) -> int:
    """``python -m envelope.trim``: one trim (``--json`` for machines) or a CSV of trims."""
    from models.aircraft import AircraftDataError

    ap = argparse.ArgumentParser(prog="python -m envelope.trim", description=__doc__.split("\n\n")[0])
    ap.add_argument("--h-m", type=float, help="altitude [m]")
    ap.add_argument("--v-mps", type=float, help="true airspeed [m/s]")
    ap.add_argument("--gamma-deg", type=float, default=0.0, help="flight-path angle [deg] (default 0)")
    ap.add_argument("--psidot-degps", type=float, default=0.0, help="turn rate [deg/s], > 0 right (default 0)")
    ap.add_argument("--failure", default="none", help="none | rudder-jam:DEG | aileron-jam:DEG | "
                    "elevator-jam:DEG | damage:K | ... (models.failures)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--csv", metavar="IN", help="trim every row of IN (h_m, V_mps, gamma_deg, psidot_degps, failure)")
    ap.add_argument("--out", metavar="OUT", help="CSV written by --csv")
    ap.add_argument("--aircraft", default="gtm", choices=AIRCRAFT, help="the aircraft (default gtm)")
    ap.add_argument("--aero-db", help="the GTM's NASA aero database (default: $GTM_AERO_DB, else data/)")
    args = ap.parse_args(argv)
    from models.outputs import OutputError, check_output_file

    try:
        if args.csv:
            if not args.out:
                ap.error("--csv needs --out")
            _read_csv(args.csv)                     # the input and the output checked before any work
            check_output_file(Path(args.out))
            return _trim_csv(load_aircraft(args.aircraft, args.aero_db), args.csv, args.out)
        if args.h_m is None or args.v_mps is None:
            ap.error("give --h-m and --v-mps (or --csv IN --out OUT)")
        aircraft = load_aircraft(args.aircraft, args.aero_db)
        failure = Failure.parse(args.failure, aircraft.failures)
        check_manoeuvres(args.h_m, args.v_mps, args.gamma_deg * DEG, args.psidot_degps * DEG)
        tr = Trimmer(aircraft, failure)
        d = tr.trim(args.h_m, args.v_mps, args.gamma_deg * DEG, args.psidot_degps * DEG).to_json_dict()
    except (TrimInputError, FailureError, AircraftDataError, OutputError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    if args.json:
        print(json.dumps(d))
    else:
        _print_human(d)
    return ExitCode.OK if d["status"] != "not converged" else ExitCode.NO_SAFE_TRAJECTORY


if __name__ == "__main__":
    raise SystemExit(main())
