"""The trajectory optimal control problem (paper eqs. 27-35, 47), transcribed by LGR collocation.

States x = (x, y, h, psi) [m, m, m, rad] in the north-east frame of :mod:`planner.frame`; controls u = (V, gamma, psidot) [m/s, rad, rad/s]:

    x_dot = V cos(gamma) cos(psi),  y_dot = V cos(gamma) sin(psi),  h_dot = V sin(gamma),
    psi_dot = psidot                                                   (eqs. 27-30)

free final time, cost J = int_0^tf u^T R u dt (+ an optional terminal cost for the piecewise
mode), initial state at the failure, final position and elevation at the runway threshold
(optional final heading), and path constraints at every node: (V, gamma, psidot) inside the
estimated impaired envelope at the node's altitude, and terrain clearance.

An :class:`OCP` is one NLP for one mesh and one role (:mod:`planner.roles`: one-piece, guide,
segment, approach), built once (IPOPT via ``casadi.nlpsol``) and solved many times: start and
runway enter through the variable bounds, the terminal target through the named parameters
(:data:`PARAMETERS`, filled from a :class:`Target`). Its constraint rows are named blocks
(``OCP.rows``). Variables are scaled to O(1).
"""
from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from models.atmosphere import H_RANGE_M
from models.outputs import raise_if_interrupted
from models.units import DEG
from planner import world as worlds
from planner.collocation import Mesh
from planner.envelope_constraint import EnvelopeConstraint
from planner.parametric_envelope import HESS_PAIRS, parametric_rows, supports
from planner.roles import SEGMENT_BUFFER_M, WALL_GUARD, WALL_GUARD_MAX_S, Role
from planner.solve_log import SolveRecord, record
from planner.terrain import Clearance, Terrain
from planner.world import ParametricWorld

SCALE_X = np.array([1e4, 1e4, 1e3, 1.0])           # x, y, h, psi
SCALE_U = np.array([100.0, 0.1, 0.1])              # V, gamma, psidot
SCALE_T = 1e3
# manoeuvre transitions: m/s^2, rad/s, rad/s^2 -- the planner's ceiling; the thrust, pitch and roll
# authority the impaired aircraft has left may lower each (planner.transitions.rate_limits)
UDOT_MAX = (0.5, 0.5 * DEG, 0.5 * DEG)
FEASIBLE_TOL = 1e-4           # largest violation of a scaled constraint or bound of a usable iterate
DEADLINE_STATUS = "Maximum_WallTime_Exceeded"
GUARD_STATUS = "Maximum_CpuTime_Exceeded"   # a fixed latency's hang guard (IPOPT's max_cpu_time: the process's CPU time)
ITERATIONS_STATUS = "Maximum_Iterations_Exceeded"
TF_MAX_S = 1e5                # the final time's upper bound: 28 h, beyond any descent
TAIL_POINTS = 30              # a role's safe tail is checked at this many points along it: 2 s apart on 60 s
# (10 s apart, at the F-16's 130 m/s 1.3 km, a planned tail crossed a ridge between two samples
# with 580 m of its 609.6 m clearance, and the aircraft flew it: scenarios/f16.toml)
IPOPT = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 3000,
         "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4, "ipopt.acceptable_iter": 10,
         "ipopt.mu_strategy": "adaptive", "ipopt.linear_solver": "mumps"}
# The retry of a failed guide or one-piece mesh solve (planner.continuation.MeshSolver). IPOPT
# divides its Hessian regularisation by 3 after every iteration (perturb_dec_fact = 1/3); where
# the envelope's Hessian stays indefinite it must grow it back at the next, refactorising several
# times per iteration. Measured on paper.toml's one-piece plan in the reserved envelope (112-node
# refinement): 1023 of 1071 iterations regularised, 75 s, of which 8.8 s function evaluations;
# with 0.9: 168 iterations, 1.7 s, and the whole continuation to 400 nodes solved in 42 s where it
# had been refused after 722 s; a 13.9 deg jam's guide (Monte Carlo case 19) solved in 3.4 s where
# every guess had met its deadline. But on ordinary solves the slow decay costs 2-5 times the
# iterations (the planner's test scenarios and paper.toml: 281 s against 66 s in all), so it is
# the retry, not the default.
IPOPT_RETRY = {"ipopt.perturb_dec_fact": 0.9}
# With ``[planner] resolve_diverged_guides`` (Problem.resolve_diverged; off by default, see
# planner.options), a solve whose constraint multipliers pass DIVERGED_LAMBDA for DIVERGED_ITERATIONS
# iterations in a row is stopped (a role with ``stop_diverged``: DivergenceWatch) and solved again
# from the same guess with RESOLVE_DIVERGED (planner.continuation.MeshSolver): MUMPS pivoting for
# sparsity and IPOPT's monotone barrier. Such a solve's IPOPT regularises an indefinite Hessian by
# 1e10-1e14, and MUMPS's threshold pivoting (IPOPT's default mumps_pivtol 1e-6) on that matrix delays
# pivot after pivot until its fronts are nearly dense: 0.3-0.5 s an iteration on 650 variables, most of
# it in the factorisation, where 4 ms is usual; without pivoting the same iterations cost
# milliseconds. The adaptive barrier meanwhile rises to 1e6 (docs/main-job.md, twenty-first stop;
# benchmarks/bench_pivoting.py). Measured on the developers' 2-core machine, from the same start and
# guess, the default campaign's case 40 (16.5 deg), its first guide: 60 iterations in 31.8 s with
# 1e-6 (24.7 s of it in the kernel), 0.49 s with 0; solved in 943 iterations and 112 s with the
# monotone barrier alone, in 955 and 7.1 s with both, never with the adaptive one. Case 9 (16.0 deg),
# its two guides the watch stops: solved in 769 and 787 iterations, 5.7 and 7.2 s (the first,
# unwatched with the default options: 1007 iterations, 50-82 s). Pivoting for sparsity in every
# solve was tried and not kept: every flight changed, and the campaign's case 9 was refused. Multipliers: case
# 40's guide reached 5e6 by iteration 10, 1e10 by 20 and 4e13 by 50; paper.toml's guides keep
# theirs under 1e2 (the nineteenth stop's watch, whose second solve was a limited-memory warm-up).
DIVERGED_LAMBDA = 1e10
DIVERGED_ITERATIONS = 5
DIVERGED_STATUS = "multipliers diverged"
RESOLVE_DIVERGED = {"ipopt.mumps_pivtol": 0.0, "ipopt.mu_strategy": "monotone"}


@dataclass(frozen=True)
class State:
    """Position x north, y east [m], altitude h [m], heading psi [rad] clockwise from north
    (the frame of :mod:`planner.frame`)."""

    x: float
    y: float
    h: float
    psi: float

    def array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.h, self.psi])


@dataclass(frozen=True)
class Runway:
    """Threshold position and elevation [m]; optional landing heading [rad]."""

    x: float
    y: float
    h: float
    heading: float | None = None


@dataclass(frozen=True)
class Weights:
    """R = diag(R_V, R_gamma, R_psidot) of the cost u^T R u, each control normalised by a
    reference value: 100 m/s, 20 deg, 20 deg/s. (With a larger weight on gamma the optimum
    trades descent angle for path length and takes hours to land.)"""

    V: float = 1 / 100.0**2
    gamma: float = 1 / (20 * DEG) ** 2
    psidot: float = 1 / (20 * DEG) ** 2

    def array(self) -> np.ndarray:
        return np.array([self.V, self.gamma, self.psidot])


@dataclass(frozen=True, eq=False)
class Problem:
    """Everything the NLP depends on symbolically (terrain, envelope, clearance, weights)."""

    terrain: Terrain
    clearance: Clearance
    envelope: EnvelopeConstraint
    weights: Weights = field(default_factory=Weights)
    h_max: float = 12_000.0
    wind: object = None          # planner.disturbances.Wind, known to the planner (None: still air)
    speed_floor: object = None   # planner.speed_floor.SpeedFloor: a stall margin, one row per node
    udot_max: tuple = UDOT_MAX   # transition rate limits (V, gamma, psidot) [m/s^2, rad/s, rad/s^2]
    rate_limits: object = None   # planner.transitions.RateLimits they came from (None: the ceiling as given)
    iteration_budgets: bool = False  # each solve's budget in IPOPT iterations (planner.roles.ITERATIONS), the
                                     # wall clock only a guard: a fixed-latency run plans alike on any machine
    trim_check: object = None    # planner.trimmable.TrimCheck: every flown piece re-trimmed before it is
                                 # returned, and repaired where a manoeuvre does not trim (None: not checked)
    tracking_buffer_m: float = SEGMENT_BUFFER_M  # the flown roles' clearance buffer ([planner] tracking_buffer_m)
    resolve_diverged: bool = False   # the roles with stop_diverged are watched ([planner] resolve_diverged_guides)


@dataclass(frozen=True)
class Solution:
    """A solved mesh: state times t (n+1,), states X (n+1, 4), controls U (n, 3) at the nodes."""

    mesh: Mesh
    t0: float
    tf: float
    X: np.ndarray
    U: np.ndarray
    cost: float
    success: bool
    status: str
    iterations: int
    solve_s: float
    trim_cuts: tuple = ()     # planner.trimmable.Cut: the bounds that repaired manoeuvres which did not trim

    @property
    def timed_out_failed(self) -> bool:
        """Stopped by its wall-clock budget without a usable iterate. Where it stopped depends on
        the machine's speed and load, so it must not seed another solve: a plan would then
        differ from run to run (measured on paper.toml: touchdown -151, -143 and +11 m along
        the runway in three runs with the same fixed latency)."""
        return not self.success and self.status.startswith("deadline")

    @property
    def guard_stopped(self) -> bool:
        """Stopped by its hang guard (a fixed latency's CPU-time bound, :data:`GUARD_STATUS`) without
        a usable iterate: its iterations cost hundreds of times a normal one's."""
        return not self.success and self.status.startswith("CPU-time guard")

    @property
    def diverged(self) -> bool:
        """Stopped because its multipliers diverged (:class:`DivergenceWatch`)."""
        return not self.success and self.status.startswith(DIVERGED_STATUS)

    @property
    def ran_away(self) -> bool:
        """Failed after running away: stopped by its hang guard, or stopped for diverging
        multipliers (and solved again with :data:`RESOLVE_DIVERGED`, in vain): a retry of its guess, or the
        guess on a finer mesh, runs away too (the default campaign's cases 40 and 85)."""
        return self.guard_stopped or (not self.success and DIVERGED_STATUS in self.status)

    @property
    def t(self) -> np.ndarray:
        return self.t0 + (self.mesh.tau_states + 1) * (self.tf - self.t0) / 2

    @property
    def t_nodes(self) -> np.ndarray:
        return self.t[:-1]

    def tau_of(self, t) -> np.ndarray:
        return 2 * (np.asarray(t, float) - self.t0) / (self.tf - self.t0) - 1

    def states_at(self, t) -> np.ndarray:
        return self.mesh.interpolate_states(self.X, np.clip(self.tau_of(t), -1, 1))

    def controls_at(self, t) -> np.ndarray:
        return self.mesh.interpolate_controls(self.U, np.clip(self.tau_of(t), -1, 1))

    def dense(self, per_interval: int = 10):
        """Times, states, controls at ``per_interval`` points in every node interval. States
        follow the collocation polynomials; controls, the manoeuvre sequence actually flown,
        blend linearly from node to node (a polynomial through the nodes would overshoot
        limits that the nodes sit on)."""
        ts = self.t
        pts = np.concatenate([np.linspace(a, b, per_interval, endpoint=False) for a, b in zip(ts[:-1], ts[1:])]
                             + [ts[-1:]])
        Uext = np.vstack([self.U, self.U[-1:]])       # LGR has no control at tau = +1: hold the last
        U = np.column_stack([np.interp(pts, ts, Uext[:, j]) for j in range(3)])
        return pts, self.states_at(pts), U


def dynamics(X, U, wind=None):
    """Eqs. 27-30 (CasADi or numpy rows): columns x, y, h, psi; V, gamma, psidot. With a
    :class:`planner.disturbances.Wind` the position rates are over the ground (the MFE and
    psi stay air-relative): x_dot += W_north(h), y_dot += W_east(h)."""
    V, g, r = U[0], U[1], U[2]
    symbolic = isinstance(V, (ca.SX, ca.MX))
    cos = ca.cos if symbolic else np.cos
    sin = ca.sin if symbolic else np.sin
    xd, yd = V * cos(g) * cos(X[3]), V * cos(g) * sin(X[3])
    if wind is not None and not wind.calm:
        wn, we = wind.expr(X[2]) if symbolic else wind.ned(X[2]).T
        xd, yd = xd + wn, yd + we
    return [xd, yd, V * sin(g), r]


def helix(X, U, t, wind=None) -> list:
    """Where the steady manoeuvre U (V, gamma, psidot) flown from the state X (x, y, h, psi)
    takes the aircraft in t seconds: eqs. 27-30 integrated in closed form (CasADi or numpy), the
    wind's drift at X's altitude added. The turn's sin(b)/b and (1 - cos b)/b (b = psidot t) are
    taken by their series near b = 0, where the closed form divides by zero."""
    V, g, r = U[0], U[1], U[2]
    symbolic = isinstance(V, (ca.SX, ca.MX)) or isinstance(X[0], (ca.SX, ca.MX))
    sin, cos = (ca.sin, ca.cos) if symbolic else (np.sin, np.cos)
    b = r * t
    if symbolic:
        small = ca.fabs(b) < 1e-4
        bs = ca.if_else(small, 1.0, b)            # no 0/0 in the branch not taken
        S, C = ca.if_else(small, 1 - b**2 / 6, sin(bs) / bs), ca.if_else(small, b / 2, (1 - cos(bs)) / bs)
    else:
        small = np.abs(b) < 1e-4
        bs = np.where(small, 1.0, b)
        S, C = np.where(small, 1 - b**2 / 6, np.sin(bs) / bs), np.where(small, b / 2, (1 - np.cos(bs)) / bs)
    d = V * cos(g) * t
    x = X[0] + d * (cos(X[3]) * S - sin(X[3]) * C)
    y = X[1] + d * (sin(X[3]) * S + cos(X[3]) * C)
    if wind is not None and not wind.calm:
        wn, we = wind.expr(X[2]) if symbolic else wind.ned(X[2])
        x, y = x + wn * t, y + we * t
    return [x, y, X[2] + V * sin(g) * t, X[3] + b]


def final_heading(heading: float, psi_guess: float) -> float:
    """The landing heading as the (unwrapped) final heading state nearest the guess's: heading +
    2 pi k. A bound, not sin(psi_f - heading) = 0 with cos >= 0: that pair has a stationary point
    of its infeasibility where the guess arrives the opposite way (cos = -1, d cos/d psi = 0), and
    IPOPT's restoration stopped there with "Infeasible_Problem_Detected" (a Monte Carlo case
    with an imposed runway heading, tests/test_planner.py)."""
    return float(heading + 2 * np.pi * np.round((psi_guess - heading) / (2 * np.pi)))


def violation(w, g, lbx, ubx, lbg, ubg) -> float:
    """Largest violation of a bound or constraint by the (scaled) iterate ``w`` with constraint
    values ``g``; infinite for a non-finite iterate."""
    w, g = np.asarray(w, float), np.asarray(g, float)
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(g))):
        return np.inf
    return float(max(np.max(np.maximum(lbg - g, 0.0), initial=0.0), np.max(np.maximum(g - ubg, 0.0), initial=0.0),
                     np.max(np.maximum(lbx - w, 0.0), initial=0.0), np.max(np.maximum(w - ubx, 0.0), initial=0.0)))


def worst_rows(blocks: dict, g, lbg, ubg, w=None, lbx=None, ubx=None) -> tuple[str, float]:
    """The named block of constraint rows (or the variable bounds) that the iterate violates most,
    and by how much (scaled): what an engineer needs to act on a failed solve, beyond its total."""
    g = np.asarray(g, float)
    over = np.maximum(np.maximum(lbg - g, 0.0), np.maximum(g - ubg, 0.0))
    over = np.where(np.isfinite(g), over, np.inf)
    worst = max(((name, float(np.max(over[sl], initial=0.0))) for name, sl in blocks.items()),
                key=lambda kv: kv[1], default=("none", 0.0))
    if w is not None:
        w = np.asarray(w, float)
        b = float(np.max(np.maximum(np.maximum(lbx - w, 0.0), np.maximum(w - ubx, 0.0)), initial=0.0))
        if b > worst[1]:
            worst = ("variable bounds", b)
    return worst


# Per thread: the NLP solves it has made (solves_so_far) and the checks run before each of its solves
# (before_every_solve). A flight plans in the thread that flies it, and flights flown side by side in one
# process (a Dask worker's threads) must neither charge each other's solves nor run each other's
# allowance checks.
_THREAD = threading.local()


def _this_thread():
    if not hasattr(_THREAD, "checks"):
        _THREAD.checks, _THREAD.solves, _THREAD.builds = [], 0, 0
    return _THREAD


@contextmanager
def before_every_solve(check):
    """Run ``check()`` before every :meth:`OCP.solve` this thread makes while the context lasts (a
    flight's planning allowance, :meth:`planner.allowance.PlanningClock.check`: it may raise, and stop
    a planning call between its solves)."""
    checks = _this_thread().checks
    checks.append(check)
    try:
        yield
    finally:
        checks.remove(check)


def solves_so_far() -> int:
    """How many NLPs this thread has solved (every :meth:`OCP.solve`, a retry and a trim repair
    included). A fixed-latency flight charges each solve of a planning call
    (:mod:`planner.inflight`), counted as the difference of two readings."""
    return _this_thread().solves


PARAMETERS = ("target_x", "target_y", "target_h", "target_psi", "w_position", "w_heading", "t0")
# the failure's own numbers in every NLP, parameters so that an NLP serves any failure: the
# transition limits (V, gamma, psidot) [m/s^2, rad/s, rad/s^2] and the stall margin's floor V_E* [m/s]
FAILURE_PARAMETERS = ("udot_V", "udot_gamma", "udot_psidot", "floor_eas")


@dataclass(frozen=True)
class Target:
    """The terminal cost's aim (paper eq. 47's piecewise terminal term): a position [m] and heading
    [rad] on the guide, and the weights on the squared distance [1/km^2, altitude counted 10x] and
    on 1 - cos(heading error). Zero weights (the default): no terminal cost. ``psi`` also names the
    landing heading of a solve that imposes one."""

    x: float = 0.0
    y: float = 0.0
    h: float = 0.0
    psi: float = 0.0
    w_position: float = 0.0
    w_heading: float = 0.0

    def parameters(self, t0: float) -> np.ndarray:
        """The NLP's parameter vector, in the order of :data:`PARAMETERS`."""
        return np.array([self.x, self.y, self.h, self.psi, self.w_position, self.w_heading, t0], float)


class Rows:
    """The NLP's constraint rows in named blocks, in the order they were added."""

    def __init__(self):
        self.exprs: list = []
        self.lower: list = []
        self.upper: list = []
        self.blocks: dict[str, slice] = {}

    @property
    def size(self) -> int:
        return sum(int(np.size(lb)) for lb in self.lower)

    def add(self, name: str, exprs: list, lower: float, upper: float) -> None:
        start = self.size
        self.exprs.extend(exprs)
        self.lower.append(np.full(len(exprs), lower))
        self.upper.append(np.full(len(exprs), upper))
        self.blocks[name] = slice(start, start + len(exprs))

    def g(self):
        return ca.vertcat(*self.exprs)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.lower), np.concatenate(self.upper)


@dataclass(frozen=True)
class NodeRows:
    """The per-node constraint rows of one role's NLPs, each an SX Function of one node, built once
    and evaluated on every node in one mapped call (CasADi inlines it in C++; built node by node
    in Python, the 400-node one-piece mesh's graph took 7 s, most of it the terrain's rows):

    - ``envelope`` (h, V, gamma, psidot) -> the envelope rows (>= 0 inside the planning envelope);
    - ``stall_margin`` (h, V, psidot, V_E*) -> the stall margin's row (>= 0) with the floor's equivalent
      airspeed V_E* (a parameter: the failure's), or None where the problem has none;
    - ``clearance`` (x, y, h) -> the terrain clearance rows (>= 0), the role's buffers in them; with
      a parametric world (:mod:`planner.world`), (x, y, h, world) with the world's parameters, and
      with a parametric DEM (x, y, h, world, (z, slope)), the DEM's spline at the point a stand-in.

    :class:`OCP` builds its NLP from them, and ``benchmarks/bench_yapss.py`` gives the same Functions
    to a second transcription, so that both solve one problem."""

    envelope: ca.Function
    stall_margin: ca.Function | None
    clearance: ca.Function


def box_bounds(problem: Problem) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """((state lower, state upper), (control lower, control upper)) at every node, unscaled: x, y within
    10 000 km, h from the atmosphere's floor to the problem's ceiling, psi within 10^4 rad; V, gamma,
    psidot within the planning envelope's ranges. :meth:`OCP.bounds` and ``benchmarks/bench_yapss.py``."""
    env = problem.envelope
    states = (np.array([-1e7, -1e7, H_RANGE_M[0], -1e4]), np.array([1e7, 1e7, problem.h_max, 1e4]))
    controls = (np.array([env.V_bounds[0], env.gamma_bounds[0], env.psidot_bounds[0]]),
                np.array([env.V_bounds[1], env.gamma_bounds[1], env.psidot_bounds[1]]))
    return states, controls


def node_rows(problem: Problem, role: Role, world: ParametricWorld | None = None) -> NodeRows:
    """The per-node rows of ``role``'s NLPs on ``problem`` (:class:`NodeRows`); their terrain,
    clearance and buffer the symbolic ``world``'s where one is given (:mod:`planner.world`)."""
    env, ter, cl = problem.envelope, problem.terrain, problem.clearance
    zone = cl.h_cl > 0                      # structure: the numbers' (a parametric world's are symbols)
    buffer = role.clearance_buffer_m(problem.tracking_buffer_m)
    if world is not None:
        ter, cl, buffer = world.terrain, world.clearance, role.clearance_buffer_m(world.tracking_buffer_m)
    hs, Vs, gs, ps = (ca.SX.sym(a) for a in "hVgp")
    env_fn = ca.Function("envelope_row", [hs, Vs, gs, ps], [env.expr(hs, Vs, gs, ps)])
    eas = ca.SX.sym("eas")
    floor_fn = (None if problem.speed_floor is None else
                ca.Function("stall_margin_row", [hs, Vs, ps, eas], [problem.speed_floor.row(hs, Vs, ps, eas)]))

    def clearance_at(x, y, h) -> list:
        # the buffer tapers in the approach zone as the required clearance does (a constant
        # one would hold the aircraft above the threshold until the last node)
        taper = cl.required_expr(x, y) / cl.h_cl if zone else 1.0
        lateral = role.lateral_buffer_m * taper if role.lateral_buffer_m else 0.0
        return [(c - buffer * taper) / 100.0 for c in ter.clearance_exprs(x, y, h, cl, lateral_m=lateral)]

    xs, ys = ca.SX.sym("x"), ca.SX.sym("y")
    standins = [world.terrain.standins] if world is not None and world.grid is not None else []
    clear_fn = ca.Function("clearance_rows", [xs, ys, hs] + ([world.symbols] if world is not None else []) + standins,
                           [ca.vertcat(*clearance_at(xs, ys, hs))])
    return NodeRows(env_fn, floor_fn, clear_fn)


class DivergenceWatch(ca.Callback):
    """IPOPT's iteration callback (CasADi's ``iteration_callback``) that stops a solve once its largest
    constraint multiplier has been past :data:`DIVERGED_LAMBDA` for :data:`DIVERGED_ITERATIONS`
    iterations in a row (a NaN counts as past). It only reads the iterate: a solve it does not stop
    is exactly the solve without it."""

    def __init__(self, nx: int, ng: int, np_: int):
        ca.Callback.__init__(self)
        self._sizes = {"x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "lam_p": np_}
        self.tripped_at: int | None = None      # the iteration it stopped at (None: not stopped)
        self._iteration, self._run = 0, 0
        self.construct("divergence_watch", {})

    def reset(self) -> None:
        self.tripped_at, self._iteration, self._run = None, 0, 0

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "stop"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._sizes.get(ca.nlpsol_out(i), 1), 1)

    def eval(self, arg):
        lam = np.abs(np.asarray(arg[ca.nlpsol_out().index("lam_g")], float))
        past = bool(lam.size) and not np.all(lam <= DIVERGED_LAMBDA)
        self._run = self._run + 1 if past else 0
        stop = self._run >= DIVERGED_ITERATIONS
        if stop and self.tripped_at is None:
            self.tripped_at = self._iteration
        self._iteration += 1
        return [1 if stop else 0]


BUILT_MAX = 128               # built NLPs kept per thread, the least recently used forgotten first: a flight's
                              # prebuild is 19 per candidate runway (7 MB an approach NLP, 47 MB the 400-node
                              # one-piece mesh, measured)


@dataclass(frozen=True, eq=False)
class _Built:
    """One built NLP and its solver, shared by every :class:`OCP` of the same structure."""

    SHARED = ("n", "parametric", "symbolic_world", "repair_points", "rows_per_point", "rows", "cpu_guard",
              "max_wall_s", "max_iter", "options", "watch", "solver", "lbg", "ubg")
    world: tuple              # the terrain, clearance and wind it was built on (kept alive: a DEM keys by its id);
                              # where they are parameters (planner.world), a baked DEM alone, or nothing
    baked: object             # the envelope constraint baked in (band form; kept alive: it keys by its id), or None
    n: int
    parametric: object
    symbolic_world: object
    repair_points: int
    rows_per_point: int
    rows: dict
    cpu_guard: bool
    max_wall_s: float
    max_iter: int
    options: dict
    watch: object
    solver: object
    lbg: np.ndarray
    ubg: np.ndarray

    def serves(self, problem: Problem) -> bool:
        same_world = all(a is b or (_hashable(a) and a == b) for a, b in zip(self.world, _world(problem)))
        return same_world and (self.baked is None or self.baked is problem.envelope)


# Built NLPs by structure: everything an NLP bakes in. The failure is not part of it: its envelope's
# spline data (either form), its transition limits and its stall margin are parameters, and its
# envelope's ranges bounds, so that a solver built before the failure, or for another failure, is
# the one a failure's plan uses (issue 12). A Max-Set-of-Gaussians world's numbers are parameters
# too (planner.world), so that it keys by its structure only (the number of peaks, the clearance
# zone, the wind's form); an evenly spaced DEM by its grid's shape (its spline's coefficients parameters,
# planner.dem_spline), any other DEM by its identity, their clearance and wind parameters.
# Per thread, as the solve counts are: flights flown side by side in one process (a Dask worker's
# threads) never share a solver, whose memory and divergence watch one solve at a time may use.
_BUILT = threading.local()


def _built() -> dict:
    if not hasattr(_BUILT, "nlps"):
        _BUILT.nlps = {}
    return _BUILT.nlps


def _hashable(obj) -> bool:
    try:
        hash(obj)
    except TypeError:
        return False
    return True


def _world(problem: Problem) -> tuple:
    return problem.terrain, problem.clearance, problem.wind


def _structure(problem: Problem, mesh: Mesh, role: Role, max_wall_s, retry: bool, repair_points: int,
               resolve_diverged: bool, parametric: bool, parametric_world: bool) -> tuple:
    world = (("parametric", worlds.key(problem, worlds.grid(problem, parametric))) if parametric_world else
             tuple(w if _hashable(w) else ("id", id(w)) for w in _world(problem)))
    envelope = parametric_rows(problem.envelope).key if parametric else ("baked", id(problem.envelope))
    buffer = None if parametric_world else problem.tracking_buffer_m          # a parametric world's is a parameter
    return (world, problem.weights, buffer, problem.iteration_budgets, problem.resolve_diverged,
            problem.speed_floor is None, envelope, mesh, role, role.max_wall_s, role.max_iter, max_wall_s, retry,
            repair_points, resolve_diverged, TAIL_POINTS)


def builds_so_far() -> int:
    """NLPs built (not found built) in this thread."""
    return _this_thread().builds


def clear_built() -> None:
    """Forget every NLP this thread built: the next of each structure is built anew."""
    _built().clear()


class _DemTerms:
    """A parametric DEM's part of an NLP and of its derivatives (:mod:`planner.dem_spline`). Its
    clearance rows take stand-ins T, the spline's elevation and slope at each clearance point P(x)
    (a node, a repair point, a point of the safe tail), so that g = body(x, T(P(x))). By the chain
    rule, with D = dT/dP (a 2 x 2 block per point, the spline's) and J_P = dP/dx (the SX body's):
    dg/dx = g_x + g_T D J_P, and the Lagrangian's Hessian in x gains
    H_xT D J_P + (H_xT D J_P)' + (D J_P)' H_TT D J_P + J_P' (sum_T mu_T d2T/dP2) J_P + sum_P w_P d2P/dx2,
    mu = g_T' lambda the stand-ins' multipliers and w = D' mu the points'. The spline's intervals
    are gathered outside every derivative, as the envelope's are."""

    def __init__(self, grid, x_sx, p_sx, dem_points: list, x: ca.MX, pb: ca.MX, p: ca.MX, at: int):
        P = ca.vertcat(*[ca.vec(ca.vertcat(px, py)) for px, py, _ in dem_points])   # x_0, y_0, x_1, y_1, ...
        w = ca.SX.sym("w", P.numel())
        self.n_points = P.numel() // 2
        points = ca.Function("dem_points", [x_sx, p_sx], [P, ca.jacobian(P, x_sx)])
        self._points_hess = ca.Function("dem_points_hess", [x_sx, p_sx, w],
                                        [ca.triu(ca.hessian(ca.dot(w, P), x_sx)[0])])
        self.x, self.pb = x, pb
        self.P, self.JP = points(x, pb)
        xy = ca.reshape(self.P, 2, self.n_points)
        self._at = lambda order: grid.at(xy[0, :], xy[1, :], p, at, order)
        k = np.arange(self.n_points)
        # per point k: rows (z, slope) 2k, 2k + 1, columns (x, y) 2k, 2k + 1; nonzeros column by column
        rr = np.stack([2 * k, 2 * k + 1, 2 * k, 2 * k + 1], axis=1).ravel()
        cc = np.stack([2 * k, 2 * k, 2 * k + 1, 2 * k + 1], axis=1).ravel()
        self._block = ca.Sparsity.triplet(2 * self.n_points, 2 * self.n_points, list(map(int, rr)), list(map(int, cc)))

    def values(self, order: int) -> list:
        """T (vec of (z, slope) per point); with ``order`` 1 the spline's gradients too, 2 its Hessians too."""
        out = self._at(order)
        return [ca.vec(out[0]), *out[1:]]

    def _d(self, G: ca.MX) -> ca.MX:
        return ca.MX(self._block, ca.vec(ca.vertcat(G[0, :], G[2, :], G[1, :], G[3, :])))

    def jacobian(self, G: ca.MX) -> ca.MX:
        """dT/dx = D J_P, from the spline's gradients G (4 x points)."""
        return ca.mtimes(self._d(G), self.JP)

    def hessian(self, G: ca.MX, H: ca.MX, HxT: ca.MX, HTT: ca.MX, mu: ca.MX) -> ca.MX:
        """The Hessian's upper triangle that the stand-ins add (the class docstring), from the spline's
        gradients G and Hessians H at the points, the body's H_xT and H_TT, and mu = g_T' lambda."""
        JF = self.jacobian(G)
        A = ca.mtimes(HxT, JF)
        m = ca.reshape(mu, 2, self.n_points)
        mz, ms = m[0, :], m[1, :]
        xx, xy, yy = (mz * H[i, :] + ms * H[i + 3, :] for i in range(3))
        M = ca.MX(self._block, ca.vec(ca.vertcat(xx, xy, xy, yy)))
        wv = ca.vec(ca.vertcat(mz * G[0, :] + ms * G[2, :], mz * G[1, :] + ms * G[3, :]))
        return (ca.triu(A + A.T) + ca.triu(ca.mtimes(JF.T, ca.mtimes(HTT, JF)))
                + ca.triu(ca.mtimes(self.JP.T, ca.mtimes(M, self.JP))) + self._points_hess(self.x, self.pb, wv))


class OCP:
    """One NLP for one ``role`` (:mod:`planner.roles`) on one ``mesh``, built once, or found built
    for the same structure (another failure's, before the failure: see ``_BUILT``); :meth:`solve`
    takes start, runway, target and guess. Variables: the scaled states X (4, n+1) and controls
    U (3, n), column by column, then tf; parameters (:meth:`parameter_vector`): :data:`PARAMETERS`,
    the repair points' weights, :data:`FAILURE_PARAMETERS`, the world's (:mod:`planner.world`), the
    envelope's data and an evenly spaced DEM's (:mod:`planner.dem_spline`)."""

    def __init__(self, problem: Problem, mesh: Mesh, role: Role, max_wall_s: float | None = None,
                 retry: bool = False, repair_points: int = 0, resolve_diverged: bool = False,
                 parametric: bool | None = None):
        """``max_wall_s``: the solve's wall-clock budget (default: the role's seconds; with the
        problem's iteration budgets the role's iterations bound the solve, and the process's CPU
        time, not the wall clock, guards it at :data:`planner.roles.WALL_GUARD` times the role's
        seconds, so that a loaded machine cannot change where a reproducible run stops); ``retry``: IPOPT's options
        for the retry of a failed solve (:data:`IPOPT_RETRY`); ``repair_points``: this many extra
        clearance constraints, each at a point between the nodes that a solve names (:meth:`solve`'s
        ``repair``; unnamed ones are inert); ``resolve_diverged``: MUMPS pivoting for sparsity and the
        monotone barrier (:data:`RESOLVE_DIVERGED`), the second solve of one stopped for diverging
        multipliers. With the problem's ``resolve_diverged``, a role with ``stop_diverged`` (and not
        ``resolve_diverged``) stops a solve whose multipliers pass
        :data:`DIVERGED_LAMBDA` (:class:`DivergenceWatch`). ``parametric``: the envelope's data
        (:mod:`planner.parametric_envelope`) and the world's numbers (:mod:`planner.world`) are
        parameters where each can be (None, the default), or neither (False)."""
        self.problem, self.mesh, self.role, self.retry = problem, mesh, role, retry
        self.resolve_diverged = resolve_diverged
        parametric_world = parametric is not False and worlds.supports(problem)
        if parametric is None:
            parametric = supports(problem.envelope)
        key = _structure(problem, mesh, role, max_wall_s, retry, repair_points, resolve_diverged, parametric,
                         parametric_world)
        table = _built()
        built = table.pop(key, None)
        if built is None or not built.serves(problem):
            self._build(max_wall_s, repair_points, parametric, parametric_world)
            # what a parametric world's NLP keeps of it: a baked DEM (it keys by its identity), else nothing
            if parametric_world:
                baked_dem = not worlds.gaussian(problem) and self.symbolic_world.grid is None
                kept = (problem.terrain,) if baked_dem else ()
            else:
                kept = _world(problem)
            built = _Built(world=kept, baked=None if parametric else problem.envelope,
                           **{k: getattr(self, k) for k in _Built.SHARED})
            _this_thread().builds += 1
            while len(table) >= BUILT_MAX:
                del table[next(iter(table))]            # the least recently used first
        else:
            for k in _Built.SHARED:
                setattr(self, k, getattr(built, k))
        table[key] = built                              # the most recently used last
        self.envelope_data = (self.parametric.data(problem.envelope) if self.parametric is not None
                              else np.zeros(0))
        self.world_values = worlds.values(problem) if self.symbolic_world is not None else np.zeros(0)
        grid = self.symbolic_world.grid if self.symbolic_world is not None else None
        self.dem_data = grid.data(problem.terrain) if grid is not None else np.zeros(0)

    def _build(self, max_wall_s: float | None, repair_points: int, parametric: bool, parametric_world: bool) -> None:
        """The NLP and its IPOPT solver: everything of the problem that is not a parameter (an uneven
        DEM, the weights, the envelope's structure) baked in; the failure's transition limits, stall
        margin and envelope data, a Gaussian world's numbers and an even DEM's spline (with a
        parametric envelope), parameters (:meth:`parameter_vector`)."""
        problem, mesh, role = self.problem, self.mesh, self.role
        retry, resolve_diverged = self.retry, self.resolve_diverged
        n = mesh.n_nodes
        self.n = n
        Xs = ca.SX.sym("X", 4, n + 1)
        Us = ca.SX.sym("U", 3, n)
        Ts = ca.SX.sym("tf")
        p = ca.SX.sym("p", len(PARAMETERS))
        P = dict(zip(PARAMETERS, ca.vertsplit(p)))
        pr = ca.SX.sym("repair", repair_points * (n + 1))   # each point's weights on the n + 1 states
        pf = dict(zip(FAILURE_PARAMETERS, ca.vertsplit(ca.SX.sym("failure", len(FAILURE_PARAMETERS)))))
        # the world's twin, its numbers symbols (planner.world), or None: the world baked in
        self.symbolic_world = (worlds.symbolic(problem, worlds.grid(problem, parametric)) if parametric_world
                               else None)
        wind = self.symbolic_world.wind if self.symbolic_world is not None else problem.wind
        X = ca.diag(ca.DM(SCALE_X)) @ Xs
        U = ca.diag(ca.DM(SCALE_U)) @ Us
        tf = Ts * SCALE_T
        dt = (tf - P["t0"]) / 2
        D = ca.DM(mesh.D)
        f = ca.vertcat(*[ca.horzcat(*dynamics([X[i, k] for i in range(4)], [U[j, k] for j in range(3)], wind))
                         for k in range(n)])                                   # n x 4
        defect = (D @ X.T - dt * f) @ ca.DM(np.diag(1 / SCALE_X))              # n x 4
        rows = Rows()
        rows.add("defects", ca.vertsplit(ca.vec(defect.T)), 0.0, 0.0)
        nr = node_rows(problem, role, self.symbolic_world)
        # parametric: the envelope's rows are stand-ins E here, their values and derivatives the
        # parametric rows' (planner.parametric_envelope), their data NLP parameters
        self.parametric = parametric_rows(problem.envelope) if parametric else None
        E = ca.SX.sym("E", n * self.parametric.rows_per_node) if parametric else None
        rows.add("envelope", ca.vertsplit(E) if parametric else
                 ca.vertsplit(ca.vec(nr.envelope.map(n)(X[2, :n], U[0, :], U[1, :], U[2, :]))), 0.0, np.inf)
        if nr.stall_margin is not None:    # the stall margin, in a turn as level (planner.speed_floor)
            rows.add("stall margin", ca.horzsplit(nr.stall_margin.map(n)(X[2, :n], U[0, :], U[2, :], pf["floor_eas"])),
                     0.0, np.inf)
        clear_fn = nr.clearance
        world_args = [self.symbolic_world.symbols] if self.symbolic_world is not None else []

        grid = self.symbolic_world.grid if self.symbolic_world is not None else None
        dem_points = []               # a parametric DEM's clearance points: (x, y, their stand-ins (2 x N))

        def clearances(x, y, h) -> list:
            """The clearance rows at the points (x, y, h) (rows of equal length), point by point."""
            standins = []
            if grid is not None:      # the DEM's spline at the points: stand-ins, filled in _parametric_nlp
                standins = [ca.SX.sym(f"dem_{len(dem_points)}", 2, x.numel())]
                dem_points.append((x, y, standins[0]))
            return ca.vertsplit(ca.vec(clear_fn.map(x.numel())(x, y, h, *world_args, *standins)))

        # the fixed start (and a fixed end at the runway) is checked by the scenario; a free end is constrained
        rows.add("clearance", clearances(X[0, 1:n], X[1, 1:n], X[2, 1:n]), 0.0, np.inf)
        if role.terminal_cost:
            rows.add("end clearance", clearances(X[0, n], X[1, n], X[2, n]), 0.0, np.inf)
        # the safe tail: the last manoeuvre, held on from the free end (as it is flown should the
        # next plan be late, or none come), clears the terrain for the role's tail
        if role.safe_tail_s > 0:
            tail = [helix([X[i, n] for i in range(4)], [U[j, n - 1] for j in range(3)], t, wind)
                    for t in np.linspace(0, role.safe_tail_s, TAIL_POINTS + 1)[1:]]
            rows.add("safe tail", clearances(*(ca.horzcat(*[pt[i] for pt in tail]) for i in range(3))), 0.0, np.inf)
        # repair points: the state polynomial at a point between the nodes is linear in the nodes'
        # states (its Lagrange weights, parameters), so its clearance is a row like a node's
        self.repair_points, self.rows_per_point = repair_points, 0
        if repair_points:
            at = X @ ca.reshape(pr, n + 1, repair_points)                      # 4 x points
            self.rows_per_point = clear_fn.size1_out(0)
            rows.add("repair clearance", clearances(at[0, :], at[1, :], at[2, :]), -np.inf, np.inf)
        # transitions between consecutive manoeuvres no faster than an aircraft can fly them:
        # |u_{k+1} - u_k| <= udot_max (t_{k+1} - t_k)  (linear in U and tf), on every flown role
        dtau = np.diff(mesh.tau)
        steps = []
        for j in range(3 if role.flown else 0):
            rate = pf[FAILURE_PARAMETERS[j]]
            for k in range(n - 1):
                span = rate * dt * dtau[k]
                steps.append((span - (U[j, k + 1] - U[j, k])) / SCALE_U[j])
                steps.append((span + (U[j, k + 1] - U[j, k])) / SCALE_U[j])
        rows.add("transitions", steps, 0.0, np.inf)
        # two unbounded rows where the landing heading's sin/cos rows were (see final_heading): they
        # constrain nothing, but IPOPT's iterates depend on them (why is not known), and without them
        # the straight-in approach of tests/test_planner.py ended with a 7 m/s speed change in its last
        # nodes; kept, so that a runway without a heading is planned exactly as before
        rows.add("unbounded heading", [ca.sin(X[3, n] - P["target_psi"]), ca.cos(X[3, n] - P["target_psi"])],
                 -np.inf, np.inf)
        self.rows = rows.blocks
        w = ca.DM(mesh.weights)
        R = problem.weights.array()
        L = sum(R[j] * U[j, :] ** 2 for j in range(3))
        J = dt * ca.dot(w, L.T)
        if role.terminal_cost:
            dist2 = ((X[0, n] - P["target_x"]) ** 2 + (X[1, n] - P["target_y"]) ** 2
                     + 10 * (X[2, n] - P["target_h"]) ** 2) / 1e6
            J = J + P["w_position"] * dist2 + P["w_heading"] * (1 - ca.cos(X[3, n] - P["target_psi"]))
        # with iteration budgets the role's budget in seconds only guards a hang, in CPU time: IPOPT's
        # max_cpu_time is the process's (getrusage), which a second process on the same cores does not
        # spend (a budget given here stands, on the wall clock)
        self.cpu_guard = bool(problem.iteration_budgets and max_wall_s is None)
        if self.cpu_guard:
            self.max_wall_s = min(WALL_GUARD * role.max_wall_s, WALL_GUARD_MAX_S)
        else:
            self.max_wall_s = float(role.max_wall_s if max_wall_s is None else max_wall_s)
        self.max_iter = role.max_iter if problem.iteration_budgets else IPOPT["ipopt.max_iter"]
        self.options = {**IPOPT, **(IPOPT_RETRY if retry or role.slow_decay else {}),
                        **(RESOLVE_DIVERGED if resolve_diverged else {}),
                        "ipopt.max_iter": self.max_iter,
                        ("ipopt.max_cpu_time" if self.cpu_guard else "ipopt.max_wall_time"): self.max_wall_s}
        x_all, p_all = ca.vertcat(ca.vec(Xs), ca.vec(Us), Ts), ca.vertcat(p, pr, *pf.values(), *world_args)
        n_p = p_all.numel() + (self.parametric.size if parametric else 0) + (grid.size if grid else 0)
        self.watch = (DivergenceWatch(x_all.numel(), rows.size, n_p)
                      if role.stop_diverged and problem.resolve_diverged and not resolve_diverged else None)
        callback = {"iteration_callback": self.watch} if self.watch else {}
        if parametric:
            nlp, derivatives = self._parametric_nlp(x_all, p_all, E, J, rows, dem_points)
            self.solver = ca.nlpsol("ocp", "ipopt", nlp, {**self.options, **derivatives, **callback})
        else:
            self.solver = ca.nlpsol("ocp", "ipopt", {"x": x_all, "f": J, "g": rows.g(), "p": p_all},
                                    {**self.options, **callback})
        self.lbg, self.ubg = rows.bounds()

    def parameter_vector(self, target: Target | None = None, t0: float = 0.0,
                         repair_weights: np.ndarray | None = None) -> np.ndarray:
        """The NLP's parameters: the target's (:data:`PARAMETERS`), the repair points' weights
        (default: none named), the failure's (:data:`FAILURE_PARAMETERS`, from the problem), its
        world's numbers (planner.world), its envelope's spline data (planner.parametric_envelope) and
        its DEM's (planner.dem_spline); none of the last three where they are baked in."""
        weights = np.zeros((self.repair_points, self.n + 1)) if repair_weights is None else repair_weights
        floor = self.problem.speed_floor
        return np.r_[(target or Target()).parameters(t0), np.ravel(weights), np.asarray(self.problem.udot_max, float),
                     floor.eas if floor is not None else 1.0, self.world_values, self.envelope_data, self.dem_data]

    def _parametric_nlp(self, x_all, p_all, E, J, rows: Rows, dem_points: list) -> tuple[dict, dict]:
        """The NLP with the envelope's rows from its parametric rows, and its derivatives assembled
        from the SX body's own and the rows' (planner.parametric_envelope): (nlp, nlpsol's
        ``grad_f``, ``jac_g`` and ``hess_lag``). With a parametric DEM (``dem_points``: each block of
        clearance points' x, y and stand-ins), the stand-ins are the DEM's spline at the points
        (:class:`_DemTerms`)."""
        pr = self.parametric
        n, nx, ng, R = self.n, x_all.numel(), rows.size, pr.rows_per_node
        g = rows.g()
        env = self.rows["envelope"]
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", ng)
        T = ca.vertcat(*[ca.vec(t) for _, _, t in dem_points]) if dem_points else ca.SX(0, 1)
        body = ca.Function("body", [x_all, p_all, E, T], [J, g])
        body_grad = ca.Function("body_grad", [x_all, p_all], [J, ca.gradient(J, x_all)])
        body_jac = ca.Function("body_jac", [x_all, p_all, E, T], [g, ca.jacobian(g, x_all), ca.jacobian(g, T)])
        lagrangian = lam_f * J + ca.dot(lam_g, g)
        hess_body = ca.Function("body_hess", [x_all, p_all, E, T, lam_f, lam_g],
                                [ca.triu(ca.hessian(lagrangian, x_all)[0]),
                                 ca.jacobian(ca.gradient(lagrangian, x_all), T), ca.hessian(lagrangian, T)[0]])
        world = self.symbolic_world
        grid_size = world.grid.size if dem_points else 0
        x, p = ca.MX.sym("x", nx), ca.MX.sym("p", p_all.numel() + pr.size + grid_size)
        lf, lg = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
        pb, at = p[: p_all.numel()], p_all.numel()
        dem = _DemTerms(world.grid, x_all, p_all, dem_points, x, pb, p, at + pr.size) if dem_points else None
        # each node's (h, V, gamma, psidot): their indices in x, and their scales
        iu = 4 * (n + 1) + 3 * np.arange(n)
        idx = np.stack([4 * np.arange(n) + 2, iu, iu + 1, iu + 2])              # (4, n)
        scale = np.array([SCALE_X[2], SCALE_U[0], SCALE_U[1], SCALE_U[2]])
        Z = ca.reshape(x[list(idx.T.ravel())], 4, n) * ca.repmat(ca.DM(scale), 1, n)
        T0 = dem.values(0)[0] if dem else ca.MX(0, 1)
        f0, g0 = body(x, pb, ca.vec(pr.rows(Z, p, at, order=0)[0]), T0)
        f1, gf = body_grad(x, pb)
        val, grad = pr.rows(Z, p, at, order=1)
        T1, DT1 = dem.values(1) if dem else (ca.MX(0, 1), None)
        g1, Jb, JbT = body_jac(x, pb, ca.vec(val), T1)
        if dem:
            Jb = Jb + ca.mtimes(JbT, dem.jacobian(DT1))
        tri = pr.rows(Z, p, at, order=2)[2]
        # the rows' Jacobian: row env.start + R k + i, columns idx[:, k], where the row depends on the
        # variable structurally (pr.patterns); nonzeros in column-major order
        grad_on, hess_on = pr.patterns
        r = env.start + np.repeat(np.arange(n * R), 4)                         # node k, row i, variable a
        c = np.repeat(idx.T, R, axis=0).ravel()
        keep = np.flatnonzero(np.tile(grad_on.ravel(), n))
        order = keep[np.lexsort((r[keep], c[keep]))]
        Jsp = ca.Sparsity.triplet(ng, nx, list(map(int, r[order])), list(map(int, c[order])))
        Je = ca.MX(Jsp, ca.vec(grad * ca.repmat(ca.DM(np.tile(scale, R)), 1, n))[list(map(int, order))])
        # their Hessians, weighted by their multipliers: the upper triangle of each node's 4 x 4 block
        pairs = np.array(HESS_PAIRS)
        hr, hc = idx[pairs[:, 0]].T.ravel(), idx[pairs[:, 1]].T.ravel()
        keep = np.flatnonzero(np.tile(hess_on.any(axis=0), n))
        horder = keep[np.lexsort((hr[keep], hc[keep]))]
        Hsp = ca.Sparsity.triplet(nx, nx, list(map(int, hr[horder])), list(map(int, hc[horder])))
        weight = ca.DM(scale[pairs[:, 0]] * scale[pairs[:, 1]])
        lam = ca.reshape(lg[env.start: env.stop], R, n)                          # each row's multiplier
        node = sum(tri[10 * i: 10 * (i + 1), :] * ca.repmat(lam[i, :], len(pairs), 1) for i in range(R))
        He = ca.MX(Hsp, ca.vec(node * ca.repmat(weight, 1, n))[list(map(int, horder))])
        # the body's rows are linear in the stand-ins E, so its Lagrangian's Hessian in x holds none of them
        zeros_e = ca.DM.zeros(n * R)
        if dem:
            T2, DT2, HT2 = dem.values(2)
            Hb, HxT, HTT = hess_body(x, pb, zeros_e, T2, lf, lg)
            JbT2 = body_jac(x, pb, zeros_e, T2)[2]
            Hb = Hb + dem.hessian(DT2, HT2, HxT, HTT, ca.mtimes(JbT2.T, lg))
        else:
            Hb = hess_body(x, pb, zeros_e, T0, lf, lg)[0]
        nlp = {"x": x, "p": p, "f": f0, "g": g0}
        derivatives = {
            "grad_f": ca.Function("grad_f", [x, p], [f1, gf], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("jac_g", [x, p], [g1, Jb + Je], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function("hess_lag", [x, p, lf, lg], [Hb + He],
                                    ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]),
        }
        return nlp, derivatives

    def state_index(self, node: int, i: int) -> int:
        """The index of state ``i`` (x, y, h, psi) at ``node`` in the NLP's variables."""
        return 4 * node + i

    def bounds(self, start: State | np.ndarray, runway: Runway | None, t0: float = 0.0,
               tf_range=(1.0, TF_MAX_S), final_h: tuple[float, float] | None = None, final_free: bool = False,
               u0: np.ndarray | None = None, u0_dt: float = 0.0):
        """Variable bounds: start fixed; final position/elevation at the runway unless free;
        the first control within udot_max * u0_dt of ``u0`` (continuity with the previous segment)."""
        n = self.n
        prob = self.problem
        (slo, shi), (clo, chi) = box_bounds(prob)
        xlo = np.tile(slo[:, None], (1, n + 1))
        xhi = np.tile(shi[:, None], (1, n + 1))
        s = start.array() if isinstance(start, State) else np.asarray(start, float)
        xlo[:, 0] = xhi[:, 0] = s
        if runway is not None and not final_free:
            xlo[0:3, n] = xhi[0:3, n] = (runway.x, runway.y, runway.h)
        if final_h is not None:           # end no lower than final_h[0], no higher than final_h[1]
            xlo[2, n], xhi[2, n] = final_h
        ulo = np.tile(clo[:, None], (1, n))
        uhi = np.tile(chi[:, None], (1, n))
        if u0 is not None:
            span = np.array(prob.udot_max) * max(u0_dt, 0.0) + 1e-9
            ulo[:, 0] = np.maximum(ulo[:, 0], np.minimum(u0 - span, uhi[:, 0]))
            uhi[:, 0] = np.minimum(uhi[:, 0], np.maximum(u0 + span, ulo[:, 0]))
        lbx = np.concatenate([(xlo / SCALE_X[:, None]).ravel(order="F"), (ulo / SCALE_U[:, None]).ravel(order="F"),
                              [max(tf_range[0], t0 + 1.0) / SCALE_T]])
        ubx = np.concatenate([(xhi / SCALE_X[:, None]).ravel(order="F"), (uhi / SCALE_U[:, None]).ravel(order="F"),
                              [tf_range[1] / SCALE_T]])
        return lbx, ubx

    def cut(self, lbx, ubx, cuts) -> tuple[np.ndarray, np.ndarray]:
        """The variable bounds with each :class:`planner.trimmable.Cut` applied: its control at
        its node bounded from below or above (never past the other bound: a cut that cannot be
        met leaves the node at that bound, and the next re-trim finds it again)."""
        lbx, ubx = lbx.copy(), ubx.copy()
        for c in cuts:
            i = 4 * (self.n + 1) + 3 * c.node + c.control
            v = c.value / SCALE_U[c.control]
            if c.lower:
                lbx[i] = min(max(lbx[i], v), ubx[i])
            else:
                ubx[i] = max(min(ubx[i], v), lbx[i])
        return lbx, ubx

    def solve(self, lbx, ubx, guess: tuple[np.ndarray, np.ndarray, float], target: Target | None = None,
              heading: float | None = None, t0: float = 0.0, end_fixed: bool = False,
              repair: np.ndarray | None = None) -> Solution:
        """Solve from a guess (states (n+1, 4), controls (n, 3), tf) toward ``target`` (default:
        none); ``heading``: the landing heading, imposed; ``end_fixed`` drops the end clearance
        rows of a final state fixed at the runway (checked by the scenario); ``repair``: the
        Lagrange weights (m, n+1) of m <= ``repair_points`` points whose clearance is constrained
        (:meth:`planner.collocation.Mesh.interpolate_states` of the identity)."""
        X0, U0, tf0 = guess
        x0 = np.concatenate([(X0.T / SCALE_X[:, None]).ravel(order="F"), (U0.T / SCALE_U[:, None]).ravel(order="F"),
                             [tf0 / SCALE_T]])
        x0 = np.clip(x0, lbx, ubx)
        target = target or Target()
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        if end_fixed and "end clearance" in self.rows:
            lbg[self.rows["end clearance"]] = -np.inf
        weights = np.zeros((self.repair_points, self.n + 1))
        if repair is not None and len(repair):
            repair = np.atleast_2d(np.asarray(repair, float))
            if len(repair) > self.repair_points or repair.shape[1] != self.n + 1:
                raise ValueError(f"{repair.shape} repair weights for {self.repair_points} points of {self.n + 1} states")
            weights[: len(repair)] = repair
            first = self.rows["repair clearance"].start
            lbg[first: first + len(repair) * self.rows_per_point] = 0.0
        if heading is not None:       # the final heading, a bound (see final_heading)
            target = replace(target, psi=heading)
            i = self.state_index(self.n, 3)
            lbx, ubx = lbx.copy(), ubx.copy()
            lbx[i] = ubx[i] = final_heading(heading, X0[-1, 3]) / SCALE_X[3]
            x0[i] = lbx[i]
        t = time.perf_counter()
        here = _this_thread()
        for check in list(here.checks):
            check()
        here.solves += 1
        cpu = time.process_time()
        if self.watch is not None:
            self.watch.reset()
        r = self.solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=self.parameter_vector(target, t0, weights))
        solve_s, cpu_s = time.perf_counter() - t, time.process_time() - cpu
        raise_if_interrupted()           # a Ctrl-C or SIGTERM the solver swallowed
        st = self.solver.stats()
        w = np.array(r["x"]).ravel()
        success, status = bool(st["success"]), str(st["return_status"])
        if self.watch is not None and self.watch.tripped_at is not None:
            success, status = False, (f"{DIVERGED_STATUS}: past {DIVERGED_LAMBDA:g} for {DIVERGED_ITERATIONS} "
                                      f"iterations, stopped at iteration {self.watch.tripped_at}")
        g = np.array(r["g"]).ravel()
        if not success:                     # which constraints the last iterate violates most
            worst, most = worst_rows(self.rows, g, lbg, ubg, w, lbx, ubx)
            where = f", most in the {worst}" + ("" if worst == "variable bounds" else " rows")
        capped = status == ITERATIONS_STATUS and self.problem.iteration_budgets
        spent = (f"deadline of {self.max_wall_s:g} s" if status == DEADLINE_STATUS else
                 f"CPU-time guard of {self.max_wall_s:g} s" if status == GUARD_STATUS else
                 f"iteration budget of {self.max_iter}" if capped else None)
        if spent:                           # the budget is spent: its last iterate, if feasible, is the answer
            viol = violation(w, g, lbx, ubx, lbg, ubg)
            success = viol <= FEASIBLE_TOL
            status = f"{spent}: " + ("feasible iterate kept" if success else
                                     f"no feasible iterate (violation {viol:.1e}{where})")
        elif not success and most > FEASIBLE_TOL:
            status = f"{status} (last iterate: violation {most:.1e}{where})"
        n = self.n
        X = (w[: 4 * (n + 1)].reshape(n + 1, 4) * SCALE_X)
        U = (w[4 * (n + 1): 4 * (n + 1) + 3 * n].reshape(n, 3) * SCALE_U)
        tf = float(w[-1] * SCALE_T)
        iterations = int(st.get("iter_count", -1))
        record(SolveRecord(self.role.name, self.mesh.n_nodes, iterations, cpu_s, success, status))
        return Solution(self.mesh, t0, tf, X, U, float(r["f"]), success, status, iterations, solve_s)


def running_cost(problem: Problem, sol: Solution) -> float:
    """int u^T R u dt of a solution (paper eq. 47, without terminal costs)."""
    R = problem.weights.array()
    L = (sol.U**2 * R).sum(axis=1)
    return float((sol.tf - sol.t0) / 2 * sol.mesh.weights @ L)
