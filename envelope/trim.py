"""Steady-manoeuvre trim of an (impaired) aircraft, single and batched (paper §II.A; SPEC §10).

Any aircraft behind the seam (:class:`models.aircraft.Aircraft`: the GTM T2, the F-16).

Given altitude h, true airspeed V, flight-path angle gamma and turn rate psidot, solve the
six force and moment balances u_dot = v_dot = w_dot = p_dot = q_dot = r_dot = 0 for
alpha, phi, throttle and the free grouped surfaces; beta is an unknown when one surface
group is lost (jammed or zero gain), otherwise beta = 0 and all three groups are free.
theta follows from the rate-of-climb relation and p, q, r from the turn kinematics.
Each converged trim is linearised (8 states, central differences, SPEC §10) and
classified: eigenvalues, stability, controllability with the lost surfaces removed.

The parts, one module each: this one (the trim problem and :class:`Trimmer`, with its grid
continuation), :mod:`envelope.batch` (compiled, mapped Functions on columns),
:mod:`envelope.newton` (the batched root finder), :mod:`envelope.trim_result` (what a trim
returns), :mod:`envelope.linear` (named linear models, stability, controllability) and
:mod:`pipelines.trim` (the command line)::

    python -m pipelines.trim --h-m 6000 --v-mps 50 --gamma-deg -2.5 --psidot-degps -5 \
        --failure rudder-jam:10 --json
    python -m pipelines.trim --csv points.csv --out trims.csv
    python -m pipelines.trim --aircraft f16 --h-m 0 --v-mps 153 --json
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from envelope import newton
from envelope.batch import Batched, compile_function
from envelope.linear import STATES8, LinearModels, linear_analysis
from envelope.newton import TOL
from envelope.trim_result import (CONVERGED, LIMITS_VIOLATED, NOT_CONVERGED, STATUS_NAMES, VIOLATION_NAMES,
                                  TrimBatch, TrimResult)
from models.aircraft import COMMANDS, Aircraft, ControlLayout
from models.atmosphere import H_RANGE_M
from models.failures import Failure, FailureError
from models.units import DEG

__all__ = ["Trimmer", "TrimProblem", "Structure", "Manoeuvre", "TrimInputError", "check_manoeuvres",
           "theta_from_gamma", "turn_rates", "STEP_X8", "STEP_G", "COMMANDS", "STATES8", "TOL",
           # what a trim returns and how it is classified (envelope.trim_result, envelope.linear)
           "TrimResult", "TrimBatch", "CONVERGED", "NOT_CONVERGED", "LIMITS_VIOLATED", "STATUS_NAMES",
           "VIOLATION_NAMES", "LinearModels", "linear_analysis"]

# central-difference steps (SPEC §10): V 0.003 m/s; angles and rates 1e-4; surfaces 0.01 deg; throttle 0.001
STEP_X8 = np.array([0.003, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4])
STEP_G = np.array([0.01 * DEG, 0.01 * DEG, 0.01 * DEG, 0.001])
REPAIR_ROUNDS = None     # trim_grid's repair: rounds of its flood fill (None: until a round fixes nothing)
CONTINUED_FROM_MPS = 55.0  # a cold single trim that does not converge is continued in V from here ...
CONTINUED_STEP_MPS = 2.0   # ... in steps of at most this (Trimmer.trim)
# the neighbours the repair's second flood fill (retry_limits, mirror_seeds) seeds from: 1 gamma, 2 psidot,
# 3 V. With psidot and V only, whole gamma slices stayed on a wrong branch (the elevator jam of 1.25 deg
# at sea level: 94 and 100 MFE points at gamma 1 and 2 deg, where its other slices have 246-271)
SECOND_REPAIR_AXES = (1, 2, 3)
# the unknowns whose sign the mirror image (left for right: psidot, beta, phi, p, r negated) flips
MIRRORED = frozenset({"beta", "phi", "aileron", "rudder"})


def mirror_rows(psidot: np.ndarray) -> np.ndarray:
    """For each turn rate of the axis ``psidot`` [rad/s], the index of its mirror image -psidot on
    the axis (-1 where it has none)."""
    psidot = np.asarray(psidot, float)
    return np.array([int(np.argmin(np.abs(psidot + p))) if np.isclose(psidot, -p, rtol=0, atol=1e-9).any()
                     else -1 for p in psidot])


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
    if np.any(np.asarray(h) < H_RANGE_M[0]) or np.any(np.asarray(h) > H_RANGE_M[1]):
        raise TrimInputError(f"altitude h must lie in the troposphere model's range, {H_RANGE_M[0]:.0f} .. "
                             f"{H_RANGE_M[1]:.0f} m (SPEC §8)")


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


class TrimProblem:
    """The trim equations of one failure structure, compiled once; jam angles are parameters.

    Batched Functions (:class:`envelope.batch.Batched`: SX, JIT-compiled when possible, called
    on columns):

    ```text
      residual(z, p) -> r        r = [V_dot/g, alpha_dot, beta_dot, p_dot, q_dot, r_dot] [1/s]
      newton(z, p) -> (r, dr/dz)
      point(z, p) -> (x8, g)     the trimmed 8-state vector and grouped commands
      linearise(x8, g, pj) -> (A 8x8, B 8x4)   the central-difference Jacobians (SPEC §10)
    ```

    and the plain Function f8(x8, g, pj) -> x8_dot, the 8-state model [V, alpha, beta, p, q, r,
    phi, theta]; p = [h, V, gamma, psidot, jam angles...], pj = [h, jam angles...].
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
        self.residual = Batched(compile_function(ca.Function("trim_r", [z, p], [r], ["z", "p"], ["r"]), jit), threads)
        self.newton = Batched(compile_function(ca.Function("trim_rj", [z, p], [r, ca.jacobian(r, z)], ["z", "p"],
                                                           ["r", "J"]), jit), threads)
        self.point = Batched(ca.Function("trim_point", [z, p], [x8, g], ["z", "p"], ["x8", "g"]), threads)
        xs, gs, pj = ca.SX.sym("x8", 8), ca.SX.sym("g", 4), ca.SX.sym("pj", 1 + n_jam)
        f8 = model.reduced_expr(xs, model.layout.vector(gs, pj[1:], fail.jams), pj[0])
        self.f8 = ca.Function("trim_f8", [xs, gs, pj], [f8], ["x8", "g", "pj"], ["x8dot"])
        # central differences (SPEC §10 steps) in one Function: the 24 perturbed evaluations
        # share every subexpression that a perturbation leaves unchanged (ca.cse)
        cols = [(self.f8(xs + d, gs, pj) - self.f8(xs - d, gs, pj)) / (2 * d[j])
                for j, d in enumerate(np.diag(STEP_X8))]
        cols_b = [(self.f8(xs, gs + d, pj) - self.f8(xs, gs - d, pj)) / (2 * d[j])
                  for j, d in enumerate(np.diag(STEP_G))]
        self.linearise = Batched(compile_function(ca.Function("trim_lin", [xs, gs, pj],
                                                              [ca.horzcat(*cols), ca.horzcat(*cols_b)],
                                                              ["x8", "g", "pj"], ["A", "B"]), jit), threads)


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
        """Batched root finding on columns of P, Z0 (6 x N): :func:`envelope.newton.solve`.
        Returns (Z, R, J, iterations): the best iterates and their residuals (6 x N)."""
        return newton.solve(self.problem.residual, self.problem.newton, P, Z0, J0, max_iter)

    # -- classification
    def classify(self, X8: np.ndarray, G: np.ndarray, h: np.ndarray):
        """Central-difference linearisation of the 8-state model at each trim (SPEC §10), its
        eigenvalues, stability and PBH controllability with the lost surfaces removed.

        Returns (eigenvalues N x 8, stable, marginal, controllable, rank).
        """
        lin = self.linearise(X8, G, h).with_inputs(self.structure.inputs)
        return linear_analysis(lin.A, lin.B, X8[0])

    def linearise(self, X8: np.ndarray, G: np.ndarray, h: np.ndarray) -> LinearModels:
        """The 8-state models (SPEC §10, central differences) at states X8 (8 x N) and grouped
        controls G (4 x N) at altitudes h (N): named :class:`envelope.linear.LinearModels`."""
        PJ = np.vstack([np.asarray(h, float)] + [np.full(X8.shape[1], v) for v in self._jam])
        return LinearModels.from_columns(*self.problem.linearise(X8, G, PJ))


    def _violations(self, X8: np.ndarray, G: np.ndarray, gamma: np.ndarray) -> np.ndarray:
        """(N, len(VIOLATION_NAMES)): which of the aircraft's trim limits (SPEC §10) each point
        (states X8 8 x N, grouped controls G 4 x N, a lost group at its jam value) violates."""
        vals = {"elevator": G[0], "aileron": G[1], "rudder": G[2], "phi": X8[6], "alpha": X8[1],
                "gamma": gamma, "throttle": G[3]}
        viol = np.zeros((X8.shape[1], len(VIOLATION_NAMES)), bool)
        for j, name in enumerate(VIOLATION_NAMES):
            lo, hi = self.aircraft.trim_limits[name]
            viol[:, j] = (vals[name] < lo - 1e-9) | (vals[name] > hi + 1e-9)   # 1e-9: round-off
        return viol

    def _grouped(self, Z: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States X8 (8 x N) and grouped controls G (4 x N) of unknowns Z at parameters P, a lost
        group reporting its jam value."""
        X8, G = self.problem.point(Z, P)
        for k, name in enumerate(COMMANDS[:3]):      # a lost group reports its jam value
            if name not in self.structure.free_groups:
                jams = self.failure.jammed
                segs = self.aircraft.layout.groups[name]
                seg, sign = next((s, sg) for s, sg in segs if s in jams) if any(
                    s in jams for s, _ in segs) else (None, 1)
                G[k] = sign * jams[seg] if seg else 0.0
        return X8, G

    def _finish(self, h, V, gamma, psidot, Z, R, its) -> TrimBatch:
        """Assemble states, grouped controls, limits, status and the linear analysis."""
        P = self._params(h, V, gamma, psidot)
        n = len(h)
        X8, G = self._grouped(Z, P)
        norm = np.abs(R).max(axis=0)
        conv = np.isfinite(norm) & (norm <= TOL)
        viol = conv[:, None] & self._violations(X8, G, gamma)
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
        """Trim one manoeuvre (SI); ``guess`` (a nearby TrimResult) makes it a fast re-trim. Without
        one, a cold trim that does not converge is continued in V from :data:`CONTINUED_FROM_MPS`
        in steps of at most :data:`CONTINUED_STEP_MPS`, each from the last (where that march
        breaks, the cold trim's answer stands): the cold guess misses trims that exist, e.g. the
        unimpaired aircraft level at 77, 79 and 81 m/s at 6000 m (tests/test_trim_invariants.py)."""
        z0 = None if guess is None or not guess.unknowns else np.array(guess.unknowns)[:, None]
        cold = self.trim_points(h, V, gamma, psidot, guess=z0).result(0)
        if guess is not None or cold.status != NOT_CONVERGED:
            return cold
        n = int(np.ceil(abs(V - CONTINUED_FROM_MPS) / CONTINUED_STEP_MPS))
        r = None
        for v in np.linspace(CONTINUED_FROM_MPS, V, n + 1):
            z = None if r is None else np.array(r.unknowns)[:, None]
            r = self.trim_points(h, v, gamma, psidot, guess=z).result(0)
            if r.status == NOT_CONVERGED:
                return cold
        return r


    def trim_grid(self, h, V, gamma, psidot, progress=None, retry_limits: bool = False,
                  mirror_seeds: bool = False) -> TrimBatch:
        """Trim the full grid h x gamma x psidot x V (1-D SI arrays) by continuation.

        Anchor: the V nearest the median and the psidot nearest 0, solved cold for every
        (h, gamma); then marched along psidot and then along V, each step warm-started from
        the last converged neighbour with its Jacobian (Broyden updates); finally, points that
        failed are retried from converged grid neighbours, round after round from the points the
        last round fixed (a flood fill), until no more converge. Points are returned flattened
        in C order over (h, gamma, psidot, V).

        Then, with ``retry_limits``, the flood fill again with a root outside the trim limits counted
        as not trimmed: retried from neighbours within them, replaced only by a root within them; with
        ``mirror_seeds``, each point also from the mirror image of its mirror point's unknowns
        (:data:`MIRRORED`), for a left-right symmetric failure. A failure can have several roots at a
        manoeuvre, and the march stays on the branch it is on: the elevator jam's false holes
        (docs/trim.md). Every point returned is still a root of its own failure's equations.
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
        flat_p = P.reshape(P.shape[0], -1)
        Zf, Rf = Z.reshape(6, -1), R.reshape(6, -1)
        mirror_row = mirror_rows(ps)         # the mirror image of each psidot row, and of the unknowns
        flip = np.array([-1.0 if u in MIRRORED else 1.0 for u in self.structure.unknowns])[:, None]

        def flood(strict: bool, mirror: bool, axes=(2, 3)) -> None:
            """The flood fill from neighbours along ``axes`` (2 psidot, 3 V; 1 gamma); ``strict``: a point
            counts as trimmed only within the trim limits (so a root that violates them is retried, and
            replaced by one that does not); ``mirror``: also from the mirror image of a point fixed in
            the last round."""
            def settled(z, r, idx):
                good = np.abs(r).max(axis=0) <= TOL
                if strict and good.any():
                    k = np.flatnonzero(good)
                    X8, G = self._grouped(z[:, k], flat_p[:, idx[k]])
                    good[k] = ~self._violations(X8, G, flat_p[2, idx[k]]).any(axis=1)   # row 2: gamma
                return good

            conv = settled(Zf, Rf, np.arange(Zf.shape[1])).reshape(shape)

            def retry(todo, src, sign=1.0) -> int:
                """Points todo (flat) from the unknowns at src (times ``sign``); how many it fixed."""
                if todo.size == 0:
                    return 0
                z, r, _, it = self.solve(flat_p[:, todo], Zf[:, src] * sign)
                good = settled(z, r, todo)
                Zf[:, todo[good]], Rf[:, todo[good]] = z[:, good], r[:, good]
                its.reshape(-1)[todo] += it
                conv.reshape(-1)[todo[good]] = True
                return int(good.sum())

            fresh = conv.copy()                              # round 1: from every converged point
            for _ in range(npsi + nv if REPAIR_ROUNDS is None else REPAIR_ROUNDS):
                before = conv.copy()
                fixed = 0
                for axis in axes:
                    for step in (1, -1):
                        nb_conv = np.roll(fresh, step, axis=axis)
                        edge = [slice(None)] * 4
                        edge[axis] = 0 if step == 1 else -1
                        nb_conv[tuple(edge)] = False
                        todo = np.flatnonzero((~conv & nb_conv).ravel())
                        src = list(np.unravel_index(todo, shape))
                        src[axis] = src[axis] - step
                        fixed += retry(todo, np.ravel_multi_index(src, shape))
                if mirror:
                    has = mirror_row >= 0
                    seen = np.zeros(shape, bool)
                    seen[:, :, has] = fresh[:, :, mirror_row[has]]
                    todo = np.flatnonzero((~conv & seen).ravel())
                    ih, ig, ip, iv = np.unravel_index(todo, shape)
                    fixed += retry(todo, np.ravel_multi_index((ih, ig, mirror_row[ip], iv), shape), flip)
                if fixed == 0:
                    break
                fresh = conv & ~before

        flood(strict=False, mirror=False)
        if retry_limits or mirror_seeds:
            flood(strict=retry_limits, mirror=mirror_seeds, axes=SECOND_REPAIR_AXES)
        Zf = np.where(np.isfinite(Z), Z, 0.0).reshape(6, -1)
        batch = self._finish(H.ravel(), Vs.ravel(), Gm.ravel(), Ps.ravel(), Zf, R.reshape(6, -1), its.ravel())
        return batch


def _as_arrays(*xs):
    arrs = np.broadcast_arrays(*[np.atleast_1d(np.asarray(x, float)) for x in xs])
    return [a.ravel().copy() for a in arrs]
