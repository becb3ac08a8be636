"""A first guess for the planner: a terrain-aware route plus a descent loop.

1. Route: shortest 8-connected path on a coarse grid (``scipy.sparse.csgraph.dijkstra``) from
   the start to the runway through cells a straight descent toward the runway at gamma_d
   would clear: a cell is blocked when terrain + required clearance exceeds
   h_runway + d_runway tan(gamma_d) (the descent cone) or the start altitude. Where that
   leaves no corridor (a start low on a slope, mid-flight), cells under the descent cone from
   the start, h_0 - d_start tan(gamma_d), are free too; and where even that leaves none (an
   aircraft mid-flight already inside its clearance band), the route is found over the terrain
   alone: the guess need not be feasible, the NLP imposes the clearance.
2. Altitude: a start within 4.5 deg of the runway along the route flies the route straight down;
   otherwise the route is flown at gamma_d from the altitude h_a = h_rw + L_route tan(gamma_d),
   and the excess altitude h_0 - h_a is lost first in one circular loop tangent to the initial
   heading, turning the way the impaired envelope turns best, long enough to need no
   steeper path than gamma_d.

The guess need not be feasible; the collocation solves repair it. One wide loop (not a tight
helix) is what a minimum-effort optimum looks like, and what a 20-node mesh can represent.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from planner.ocp import Runway, State
from planner.terrain import Clearance, Terrain

GAMMA_D = np.deg2rad(3.5)
GAMMA_STRAIGHT = np.deg2rad(4.5)   # steepest straight-in descent of a guess (the limit is 5 deg)
GAMMA_SHALLOW = np.deg2rad(1.0)    # a one-way guess's descent low down, after its steep descent high up


class NoRoute(RuntimeError):
    """No corridor through the terrain from the start to the runway."""


def route(terrain: Terrain, clearance: Clearance, start: State, runway: Runway, cell: float = 400.0,
          margin: float = 15_000.0, gamma_d: float = GAMMA_D, from_start: bool = False) -> np.ndarray:
    """Polyline (m, 2) from start to runway avoiding blocked cells. ``from_start`` also frees the
    cells under the descent cone from the start (for a start low on a slope, mid-flight)."""
    x0, x1 = min(start.x, runway.x) - margin, max(start.x, runway.x) + margin
    y0, y1 = min(start.y, runway.y) - margin, max(start.y, runway.y) + margin
    xs, ys = np.arange(x0, x1 + cell, cell), np.arange(y0, y1 + cell, cell)
    X, Y = np.meshgrid(xs, ys)
    z = terrain.elevation(X, Y) + clearance.required(X, Y)
    cone = runway.h + clearance.distance(X, Y) * np.tan(gamma_d)
    if from_start:      # also what a descent at gamma_d from the start clears
        cone = np.maximum(cone, start.h - np.hypot(X - start.x, Y - start.y) * np.tan(gamma_d))
    blocked = z > np.minimum(cone, start.h)
    for px, py in ((start.x, start.y), (runway.x, runway.y)):   # the end points themselves are free
        blocked[int(np.argmin(np.abs(ys - py))), int(np.argmin(np.abs(xs - px)))] = False
    ny, nx = X.shape
    idx = np.arange(nx * ny).reshape(ny, nx)
    rows, cols, wts = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ya, xa = slice(max(0, -dy), ny - max(0, dy)), slice(max(0, -dx), nx - max(0, dx))
        yb, xb = slice(ya.start + dy, ya.stop + dy), slice(xa.start + dx, xa.stop + dx)
        a, b = idx[ya, xa], idx[yb, xb]
        ok = ~blocked.ravel()[a.ravel()] & ~blocked.ravel()[b.ravel()]
        rows.append(a.ravel()[ok])
        cols.append(b.ravel()[ok])
        wts.append(np.full(ok.sum(), cell * np.hypot(dx, dy)))
    n = nx * ny
    G = coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    s = idx[int(np.argmin(np.abs(ys - start.y))), int(np.argmin(np.abs(xs - start.x)))]
    t = idx[int(np.argmin(np.abs(ys - runway.y))), int(np.argmin(np.abs(xs - runway.x)))]
    dist, pred = dijkstra(G, directed=False, indices=s, return_predecessors=True)
    if not np.isfinite(dist[t]):
        raise NoRoute("no corridor through the terrain reaches the runway within the descent cone "
                      f"(gamma {np.rad2deg(gamma_d):.1f} deg, clearance {clearance.h_cl:.0f} m)")
    path = [t]
    while path[-1] != s:
        path.append(pred[path[-1]])
    path = path[::-1]
    pts = np.column_stack([X.ravel()[path], Y.ravel()[path]])
    pts[0], pts[-1] = (start.x, start.y), (runway.x, runway.y)
    return _simplify(pts, blocked, xs, ys)


def _simplify(pts: np.ndarray, blocked, xs, ys) -> np.ndarray:
    """Drop intermediate points while the straight segment stays in free cells."""
    def free(a, b):
        n = int(np.ceil(np.hypot(*(b - a)) / (xs[1] - xs[0]) * 2)) + 2
        s = a + np.linspace(0, 1, n)[:, None] * (b - a)
        ix = np.clip(np.round((s[:, 0] - xs[0]) / (xs[1] - xs[0])).astype(int), 0, len(xs) - 1)
        iy = np.clip(np.round((s[:, 1] - ys[0]) / (ys[1] - ys[0])).astype(int), 0, len(ys) - 1)
        return not blocked[iy, ix][1:-1].any()

    out, i = [pts[0]], 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1 and not free(pts[i], pts[j]):
            j -= 1
        out.append(pts[j])
        i = j
    return np.array(out)


def initial_guess(terrain, clearance, start: State, runway: Runway, V: float, turn_sign: float = 1.0,
                  gamma_d: float = GAMMA_D, n: int = 2000, loop_radius: float | None = None,
                  one_way: bool = False, loose_radius: float | None = None):
    """A path sampled at n points: times t, states (n, 4), controls (n, 3), final time.

    ``loop_radius`` [m] makes the height loss a *spiral*: as many loops of at most that radius as
    it takes (the fallback for an aircraft that can only turn one way, tightly), instead of one.
    ``one_way`` (with ``loop_radius``) flies the route too turning ``turn_sign``'s way only
    (:func:`one_way_path`, never straight where ``loose_radius`` is given): a corner the other way
    becomes the long turn round; its loops are whole, at ``loop_radius``, and its descent steep while
    high and shallow low down (:func:`one_way_descent`)."""
    try:
        r = route(terrain, clearance, start, runway, gamma_d=gamma_d)
    except NoRoute:
        try:
            r = route(terrain, clearance, start, runway, gamma_d=gamma_d, from_start=True)
        except NoRoute:
            # mid-flight, an aircraft already inside the clearance band (tracking error) is boxed in
            # by its own required clearance: a guess need not be feasible, so route it over the
            # terrain alone (the NLP still imposes the clearance, and says if it cannot be met)
            bare = Clearance(0.0, clearance.runway_xy, clearance.approach_radius)
            r = route(terrain, bare, start, runway, gamma_d=gamma_d, from_start=True)
    if one_way:
        fix = None if runway.heading is None else \
            np.array([runway.x, runway.y]) - 2 * loop_radius * np.array([np.cos(runway.heading), np.sin(runway.heading)])
        r = one_way_path(r if fix is None else np.vstack([r[:-1], fix, r[-1:]]), start.psi, turn_sign, loop_radius,
                         loose_radius=loose_radius)
    seg = np.diff(r, axis=0)
    L_route = np.hypot(seg[:, 0], seg[:, 1]).sum()
    gamma_l, rho = gamma_d, loop_radius
    if one_way:
        # whole loops at the radius itself (not shrunk to fit: a tighter loop may turn faster than
        # the envelope holds), as many as bring the descent nearest gamma_d, none steeper than
        # GAMMA_STRAIGHT; the height lost evenly along all of the path
        dh, turn = max(start.h - runway.h, 0.0), 2 * np.pi * loop_radius
        loops = max(0, int(round((dh / np.tan(gamma_d) - L_route) / turn)))
        loops += max(0, int(np.ceil((dh / np.tan(GAMMA_STRAIGHT) - L_route) / turn)) - loops)
        L_loop = loops * turn          # the height itself is lost as one_way_descent says (below)
    elif start.h - runway.h <= L_route * np.tan(GAMMA_STRAIGHT):
        # straight in: the route itself loses the height, no loop (a loop in the guess stays a
        # loop in the optimum: IPOPT keeps the guess's topology)
        gamma_r, h_a, L_loop = np.arctan2(max(start.h - runway.h, 0.0), L_route), start.h, 0.0
    else:
        gamma_r, h_a = gamma_d, runway.h + L_route * np.tan(gamma_d)
        L_loop = (start.h - h_a) / np.tan(gamma_d)
    pts = []
    if L_loop > 0:
        loops = int(round(L_loop / (2 * np.pi * rho))) if one_way else \
            1 if loop_radius is None else max(1, int(np.ceil(L_loop / (2 * np.pi * loop_radius))))
        rho = L_loop / (2 * np.pi * loops)
        c = np.array([start.x, start.y]) + turn_sign * rho * np.array([-np.sin(start.psi), np.cos(start.psi)])
        a = np.linspace(0, 2 * np.pi * loops, 400 * loops)
        ang0 = start.psi - turn_sign * np.pi / 2
        loop = c + rho * np.column_stack([np.cos(ang0 + turn_sign * a), np.sin(ang0 + turn_sign * a)])
        pts.append(loop)
    pts.append(r)
    P = np.vstack(pts)
    d = np.r_[0.0, np.cumsum(np.hypot(*np.diff(P, axis=0).T))]
    keep = np.r_[True, np.diff(d) > 1e-6]
    P, d = P[keep], d[keep]
    s = np.linspace(0, d[-1], n)
    x, y = np.interp(s, d, P[:, 0]), np.interp(s, d, P[:, 1])
    psi = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    psi += np.round((start.psi - psi[0]) / (2 * np.pi)) * 2 * np.pi
    if one_way:
        h = one_way_descent(s, start.h, runway.h)
    else:
        h = np.where(s <= L_loop, start.h - s * np.tan(gamma_l) if L_loop > 0 else start.h,
                     h_a - (s - L_loop) * np.tan(gamma_r))
    h = np.maximum(h, runway.h)
    h[-1] = runway.h
    gamma = np.arctan2(np.gradient(h), np.gradient(s))
    t = s / (V * np.cos(gamma))
    psidot = np.gradient(psi, t)
    X = np.column_stack([x, y, h, psi])
    U = np.column_stack([np.full(n, V), gamma, psidot])
    return t, X, U, float(t[-1])


def one_way_descent(s: np.ndarray, h0: float, h_runway: float) -> np.ndarray:
    """A one-way guess's altitude [m] at distances ``s`` [m] along its path (``s[-1]`` at the
    runway): :data:`GAMMA_STRAIGHT` from the start until the line at :data:`GAMMA_SHALLOW` into the
    runway, never above the start. Steep while high, shallow low down: near its corner a one-way
    envelope holds only steep descents high up (the 16.3-deg jam at 3500 m: none shallower than 2 deg,
    the widest at 5 deg) and shallower ones lower down. The default campaign's case 9 (planned at
    16.3 deg) flew its long one-way route at its mean descent, 1.6 deg, through altitudes where no
    manoeuvre of the envelope descends that shallowly, and its guide failed at its CPU guard
    (458 s); descending so, the same guide solves."""
    return np.minimum(h0, np.maximum(h0 - s * np.tan(GAMMA_STRAIGHT), h_runway + (s[-1] - s) * np.tan(GAMMA_SHALLOW)))


ONE_WAY_STEP_M = 25.0    # the step of a one-way path's kinematic integration
ONE_WAY_MAX_FACTOR = 20.0   # a one-way path at most this many times its polyline (and a turn) long
ONE_WAY_OPEN_UP = 1.5       # a point behind is opened on the loosest turn until this many tightest radii from
                            # the tightest turn's centre (then the tight turn brings it abeam 2.5 radii away,
                            # and the arc through it, of 1.25 radii, is flown)


def one_way_path(points: np.ndarray, psi0: float, sign: float, radius: float,
                 step: float = ONE_WAY_STEP_M, loose_radius: float | None = None) -> np.ndarray:
    """The polyline ``points`` (m, 2) [m] as flown from its first point at heading ``psi0`` [rad] by
    an aircraft that turns ``sign``'s way only (+1 right, clockwise from north), at ``radius`` [m],
    and flies straight between turns: each point is steered to in turn (kinematic, ``step`` [m] at
    a time), a corner the other way taken as the long turn round (the Dubins paths of a one-way
    vehicle). An intermediate point inside the turning circle is passed once abreast of it; the
    last one is reached. A first guess: the topology a one-way-turning aircraft must fly, which
    the NLP cannot find from a path that turns both ways (IPOPT keeps the guess's topology).

    ``loose_radius`` [m]: an aircraft that cannot fly straight either (its loosest turn has that
    radius: a 16-deg jam's at 0.75 deg/s, 5 km) flies the arc through the point where the point is
    ahead on its turning side and that arc's radius lies between the two; otherwise it turns
    loosely while the point is ahead of it (within 90 deg of its heading) and at ``radius`` while it
    is behind: a trochoid, which makes 2 (loose_radius - radius) of way toward the point in each
    full turn of pi (loose_radius + radius) of path. Where that never reaches the last point, the
    path is flown again with a point behind and within :data:`ONE_WAY_OPEN_UP` tightest radii of
    the tightest turn's centre opened on the loosest turn first."""
    path, reached = _one_way_steered(points, psi0, sign, radius, step, loose_radius)
    if not reached and loose_radius is not None:
        # never reached within its budget: an aircraft that cannot fly straight circles for ever a
        # point that lies inside its tightest turn, turning loosely while the point is ahead and
        # tightly once it falls behind (the default campaign's case 85, a 15-deg jam: 716 km of
        # circles 2 km round the runway, a guess of 74 loops and 3.4 h that no guide solved). Flown
        # again, such a point is first put outside the tightest turn, on the loosest one; a path
        # that reached its points is kept as it was
        path, _ = _one_way_steered(points, psi0, sign, radius, step, loose_radius, open_up=True)
    return path


def _one_way_steered(points, psi0, sign, radius, step, loose_radius, open_up: bool = False
                     ) -> tuple[np.ndarray, bool]:
    """:func:`one_way_path`'s steering, and whether it reached the last point within its step
    budget; ``open_up``: a point behind and inside the tightest turn is opened on the loosest."""
    p, psi = np.asarray(points[0], float).copy(), float(psi0)
    out, dpsi = [p.copy()], step / radius
    loose_radius = None if loose_radius is None else max(loose_radius, 2 * radius)
    # never a hang: the path is cut (and the last point joined straight) past this many steps
    budget = int(ONE_WAY_MAX_FACTOR * (np.hypot(*np.diff(points, axis=0).T).sum() + 2 * np.pi * radius) / step)
    reached = False
    for i, w in enumerate(points[1:], 1):
        last = i == len(points) - 1
        turned = 0.0
        while len(out) < budget:
            d = w - p
            dist = float(np.hypot(*d))
            if dist <= step or (not last and dist <= radius):
                reached = last
                break
            e = (np.arctan2(d[1], d[0]) - psi + np.pi) % (2 * np.pi) - np.pi
            through = dist / (2 * np.sin(sign * e)) if 0 < sign * e <= np.pi / 2 else np.inf
            if loose_radius is not None and radius <= through <= loose_radius:   # the arc through it
                psi, turned = psi + sign * step / through, 0.0
            elif loose_radius is not None and abs(e) <= np.pi / 2:              # ahead: the loosest turn
                psi, turned = psi + sign * step / loose_radius, 0.0
            elif open_up and np.hypot(*(w - p - sign * radius * np.array([-np.sin(psi), np.cos(psi)]))) \
                    < ONE_WAY_OPEN_UP * radius:                                  # within the tightest turn
                psi, turned = psi + sign * step / loose_radius, 0.0
            elif loose_radius is None and abs(e) <= dpsi:
                psi, turned = psi + e, 0.0
            elif turned > 2 * np.pi:        # circling a point inside the turn: fly on straight, abreast of it
                if not last:
                    break
                turned = 0.0
                for _ in range(int(np.ceil(radius / step))):
                    psi += 0.0 if loose_radius is None else sign * step / loose_radius
                    p = p + step * np.array([np.cos(psi), np.sin(psi)])
                    out.append(p.copy())
                continue
            else:
                psi, turned = psi + sign * dpsi, turned + dpsi
            p = p + step * np.array([np.cos(psi), np.sin(psi)])
            out.append(p.copy())
    out.append(np.asarray(points[-1], float))
    return np.array(out), reached


MIN_TURN_RATE = np.deg2rad(1.0)   # [rad/s] a slower envelope centre is taken as 1 deg/s for a loop's radius


def envelope_turn(problem, h: float) -> tuple[float, float]:
    """(sign, turn rate [rad/s]) of the planning envelope's centre at ``h`` on a shallow descent
    (gamma = -0.05 rad): the way and how tightly the impaired aircraft turns best."""
    psidot = float(problem.envelope.center(h, -0.05)[1])
    return (np.sign(psidot) or 1.0), abs(psidot)


def first_guess(problem, start: State, runway: Runway, V0: float, turn_sign: float | None = None,
                spiral: bool = False, one_way: bool = False):
    """One descent loop turning the envelope's way (or ``turn_sign``); ``spiral``: loops at the
    radius V0 / psidot of the envelope's centre; ``one_way``: that spiral, and the route flown
    turning the envelope's way only (:func:`initial_guess`)."""
    sign, rate = envelope_turn(problem, start.h)
    radius = V0 / max(rate, MIN_TURN_RATE) if spiral or one_way else None
    # an envelope that never flies straight: its loosest turn (the less loose of the start's and the runway's)
    loosest = max(0.0, -min(other_way_rate(problem, start.h), other_way_rate(problem, runway.h)))
    loose = V0 / loosest if one_way and loosest > 0 else None
    guess = initial_guess(problem.terrain, problem.clearance, start, runway, V0,
                          turn_sign=sign if turn_sign is None else turn_sign, loop_radius=radius, one_way=one_way,
                          loose_radius=loose)
    return _at_deepest_speed(problem, *guess) if one_way else guess


def _at_deepest_speed(problem, t, X, U, tf):
    """The guess flown at the airspeed that puts each of its manoeuvres deepest inside the planning
    envelope (the greatest value of its smooth margin, :meth:`planner.envelope_constraint.
    EnvelopeConstraint.value`, over :data:`SPEED_SAMPLES` airspeeds across the envelope, smoothed
    over :data:`SPEED_SMOOTHING` points), its clock and turn rates recomputed along the same path.
    A one-way envelope is narrow (at 6000 m a 15-deg jam's spans 65-69 m/s) and holds straight
    flight at a few airspeeds only: flown at its centre airspeed, a third of the 15-deg jam's one-way
    guess lay outside it (a tenth at these)."""
    env = problem.envelope
    Vs = np.linspace(np.nanmin(env.envelope.V), np.nanmax(env.envelope.V), SPEED_SAMPLES)
    n = len(t)
    depth = env.value(np.repeat(X[:, 2], len(Vs)), np.tile(Vs, n), np.repeat(U[:, 1], len(Vs)),
                      np.repeat(U[:, 2], len(Vs))).reshape(n, len(Vs))
    V = Vs[np.argmax(depth, axis=1)]
    k = np.ones(SPEED_SMOOTHING) / SPEED_SMOOTHING
    V = np.convolve(np.pad(V, SPEED_SMOOTHING // 2, mode="edge"), k, mode="valid")[:n]
    ds = np.hypot(np.diff(X[:, 0]), np.diff(X[:, 1]))
    v_mid = 0.5 * (V[1:] + V[:-1]) * np.cos(0.5 * (U[1:, 1] + U[:-1, 1]))
    t = np.r_[0.0, np.cumsum(ds / v_mid)]
    U = np.column_stack([V, U[:, 1], np.gradient(X[:, 3], t)])
    return t, X, U, float(t[-1])


SPEED_SAMPLES = 25        # airspeeds tried per point of a one-way guess
SPEED_SMOOTHING = 21      # points (of 2000) over which its airspeeds are averaged


TURN_SAMPLES = (21, 81)    # airspeeds and turn rates per flight-path angle in turn_range's scan


def turn_range(problem, h: float) -> tuple[float, float] | None:
    """The slowest and fastest turn rates [rad/s] (+ right) of the NLP's own envelope at ``h``
    (its smooth boundary less its margin, :meth:`planner.envelope_constraint.EnvelopeConstraint.
    value`: what the solver must keep to, a little inside the estimate's), over its airspeeds and
    flight-path angles; None where it holds nothing there."""
    env = problem.envelope
    est = env.envelope
    V = np.linspace(np.nanmin(est.V), np.nanmax(est.V), TURN_SAMPLES[0])
    P = np.linspace(np.nanmin(est.psidot), np.nanmax(est.psidot), TURN_SAMPLES[1])
    VV, GG, PP = (a.ravel() for a in np.meshgrid(V, est.gamma, P, indexing="ij"))
    ok = env.value(np.full(VV.shape, float(h)), VV, GG, PP) >= 0
    return (float(PP[ok].min()), float(PP[ok].max())) if ok.any() else None


def other_way_rate(problem, h: float) -> float:
    """The fastest turn [rad/s] the NLP's envelope holds at ``h`` (:func:`turn_range`) the other
    way from the way it turns best (:func:`envelope_turn`); negative where it cannot even fly
    straight (then minus its loosest turn), 0 where it holds nothing."""
    rng = turn_range(problem, h)
    if rng is None:
        return 0.0
    sign, _ = envelope_turn(problem, h)
    return rng[1] if sign < 0 else -rng[0]


def moved_to(X: np.ndarray, state: np.ndarray) -> np.ndarray:
    """The path X (m, 4: x north, y east, h, psi) moved rigidly to start at ``state`` (x, y, h, psi):
    turned about its first point by the heading difference (clockwise from north, as psi) and
    translated. Paper eqs. 27-30 in still air are invariant under that motion, so the moved path
    flies the same manoeuvres exactly (the wind, and the envelope's and the terrain's dependence
    on where it is, break the symmetry only a little over a segment)."""
    X = np.asarray(X, float)
    s = np.asarray(state, float)
    dpsi = s[3] - X[0, 3]
    c, si = np.cos(dpsi), np.sin(dpsi)
    rel = X[:, :2] - X[0, :2]
    out = X.copy()
    out[:, 0] = s[0] + c * rel[:, 0] - si * rel[:, 1]
    out[:, 1] = s[1] + si * rel[:, 0] + c * rel[:, 1]
    out[:, 2] = X[:, 2] + (s[2] - X[0, 2])
    out[:, 3] = X[:, 3] + dpsi
    return out
