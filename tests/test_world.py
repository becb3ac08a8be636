"""The world's numbers as NLP parameters (planner.world, issue 12 item 1): a Max-Set-of-Gaussians
world's peaks, clearance, runway, wind and tracking buffer, and an evenly spaced DEM's spline
(planner.dem_spline). Checked against the NLP that bakes the world in (CasADi's own constants,
its own bspline interpolant, and their derivatives), and by planning one world on NLPs built for
another."""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from tests.test_planner import MINI
from tests.test_prebuilt import guides_on_shared_and_own_nlps

WIND = {"speed_mps": 8.0, "from_deg": 230.0, "shear_mps_per_km": 2.0}


@pytest.fixture(scope="module")
def mini():
    """(scenario, problem(world)): MINI's planning problem at a 10 deg jam, its world's terrain,
    clearance and wind replaced by the keywords given."""
    from envelope.estimator import Estimator
    from planner.plan import envelope_for, problem_for
    from planner.scenario import Scenario

    sc = Scenario.from_dict(MINI)
    est = Estimator.load().conservative()
    base = problem_for(sc, est, envelope_for(sc, est, degree_deg=10.0))[0]

    def problem(**world):
        return dataclasses.replace(base, **world)

    return sc, problem


def _worlds(problem):
    """Two worlds of one structure (two peaks, a sheared wind, another runway) and a third of the
    same structure, each number of the first moved but the runway (the scenario lands there)."""
    from planner.disturbances import Wind
    from planner.terrain import Clearance, GaussianTerrain, Peak

    a = problem(terrain=GaussianTerrain((Peak(6000, 3000, 2600, 1500, 1200), Peak(3000, 5000, 1500, 900, 2000))),
                clearance=Clearance(300.0, (12000.0, 6000.0), 6000.0), wind=Wind(**WIND))
    b = problem(terrain=GaussianTerrain((Peak(5000, 1500, 2200, 1800, 1400), Peak(8000, 5500, 1000, 1100, 900)),
                                        base=40.0),
                clearance=Clearance(250.0, (12000.0, 6000.0), 5000.0),
                wind=Wind(speed_mps=5.0, from_deg=120.0, shear_mps_per_km=-1.0), tracking_buffer_m=45.0)
    return a, b


def _dem(x=None, y=None, height=900.0, east=3000.0):
    """A DEM of one hill (evenly spaced axes unless others are given)."""
    from planner.terrain import GridTerrain

    x = np.linspace(-2000, 16000, 10) if x is None else x
    y = np.linspace(-2000, 10000, 8) if y is None else y
    return GridTerrain(x, y, height * np.exp(-((x[:, None] - 6000) / 3000) ** 2 - ((y[None, :] - east) / 3000) ** 2))


UNEVEN_X = np.array([-2000.0, 0.0, 1500.0, 4000.0, 6000.0, 7000.0, 9000.0, 12000.0, 14000.0, 16000.0])


def test_the_dem_spline_with_its_coefficients_as_data_is_casadis_bspline_interpolant():
    """planner.dem_spline's spline on a DEM's parameter vector: its elevation and slope at points
    inside the DEM and beyond it (clamped) are those of CasADi's bspline interpolant and of its
    gradient (GridTerrain's baked spline), to 1e-9 m. Negative control: the coefficients laid out
    east-major instead of north-major give another surface; an uneven DEM is not supported."""
    from planner import dem_spline
    from planner.dem_spline import GridSpline
    from planner.terrain import SLOPE_EPS

    dem = _dem(height=1400.0)
    spline = GridSpline.of(dem)
    data = spline.data(dem)
    rng = np.random.default_rng(5)
    x, y = rng.uniform(-6000, 20000, 400), rng.uniform(-6000, 14000, 400)
    z, slope = spline.value(x, y, data)
    xc, yc = np.clip(x, dem.x[0], dem.x[-1]), np.clip(y, dem.y[0], dem.y[-1])
    ref_z = np.array(dem._spline(np.vstack([xc, yc]))).ravel()
    grad = np.array([np.array(dem._gradient(a, b)).ravel() for a, b in zip(xc, yc)])
    assert np.abs(z - ref_z).max() < 1e-9
    assert np.abs(slope - np.sqrt((grad ** 2).sum(axis=1) + SLOPE_EPS)).max() < 1e-12
    swapped = np.r_[data[:4], data[4:].reshape(len(dem.x), len(dem.y)).T.ravel()]
    assert np.abs(spline.value(x, y, swapped)[0] - ref_z).max() > 10.0
    assert not dem_spline.supports(_dem(x=UNEVEN_X)) and dem_spline.supports(dem)
    with pytest.raises(ValueError, match="evenly spaced grid"):
        spline.data(_dem(y=np.linspace(-2000, 10000, 9)))


def _values(ocp, x, lam, repair_weights=None):
    """g, its Jacobian and the Hessian of the Lagrangian at the scaled point x."""
    f = [ocp.solver.get_function(k) for k in ("nlp_g", "nlp_jac_g", "nlp_hess_l")]
    p = ocp.parameter_vector(repair_weights=repair_weights)
    return np.array(f[0](x, p)).ravel(), f[1](x, p)[1], f[2](x, p, 1.0, lam)


def test_the_parametric_world_is_the_baked_world(mini, monkeypatch):
    """The NLP with the world's numbers as parameters and the one with them baked in (both with
    the envelope's data parameters): constraints, Jacobian and Hessian of the Lagrangian equal, on a
    flown segment (tracking buffer, lateral buffer, safe tail in the wind) and a guide, with equal
    sparsity; on a segment and a guide over an evenly spaced DEM (its spline's coefficients
    parameters, the clearance points repair points too, some nodes beyond the DEM, where it is
    clamped; and with the sea-level row of outside = "sea-level"), against CasADi's bspline
    interpolant and its derivatives; and on a segment over an
    uneven DEM (its spline baked in, its clearance and wind parameters). Negative control: the same
    NLP filled with another world's numbers gives other clearance rows and other dynamics (the
    wind), and over a DEM another DEM of the grid gives other clearance rows."""
    import planner.ocp as ocp_module
    from planner.collocation import Mesh
    from planner.ocp import OCP, clear_built
    from planner.roles import GUIDE, SEGMENT
    from tests.test_prebuilt import _point

    _, problem = mini
    a, b = _worlds(problem)
    dem, uneven = _dem(), _dem(x=UNEVEN_X)
    grid = 4 + dem.z.size                       # the DEM's origin, spacings and coefficients
    on_dem, on_uneven = (dataclasses.replace(a, terrain=t) for t in (dem, uneven))
    rng = np.random.default_rng(11)
    cases = ((a, b, SEGMENT, Mesh.uniform(2, 5), 1 + 2 * 5, 0, False),
             (a, b, GUIDE, Mesh.uniform(5, 4), 1 + 2 * 5, 0, False),
             (on_dem, dataclasses.replace(b, terrain=dem), SEGMENT, Mesh.uniform(2, 5), 0, 2, True),
             (on_dem, dataclasses.replace(a, terrain=_dem(height=1400.0, east=5000.0)), GUIDE, Mesh.uniform(5, 4),
              0, 0, True),
             (dataclasses.replace(a, terrain=dem.with_outside("sea-level")),
              dataclasses.replace(b, terrain=dem.with_outside("sea-level")), SEGMENT, Mesh.uniform(2, 5), 0, 0, True),
             (on_uneven, dataclasses.replace(b, terrain=uneven), SEGMENT, Mesh.uniform(2, 5), 0, 0, False))
    for a, b, role, mesh, shape, repair, dem in cases:
        clear_built()
        par = OCP(a, mesh, role, repair_points=repair)
        assert par.symbolic_world is not None and par.world_values.size == shape + 4 + 4 + 1
        assert par.dem_data.size == (grid if dem else 0) and (par.symbolic_world.grid is not None) == dem
        with monkeypatch.context() as m:
            m.setattr(ocp_module.worlds, "supports", lambda problem: False)
            baked = OCP(a, mesh, role, repair_points=repair)
        assert baked.symbolic_world is None and baked.parametric is not None
        x = _point(par, rng)
        x[0: 4 * 3: 4] *= 2.0                   # the first three nodes' north doubled: beyond a DEM's 16 km
        lam = rng.normal(size=len(par.lbg))
        weights = rng.dirichlet(np.ones(par.n + 1), size=repair)
        (gp, Jp, Hp), (gb, Jb, Hb) = _values(par, x, lam, weights), _values(baked, x, lam, weights)
        assert np.abs(gp - gb).max() < 1e-9
        if not dem:
            assert Jp.sparsity() == Jb.sparsity() and Hp.sparsity() == Hb.sparsity()
        Jp, Jb, Hp, Hb = (np.array(ca.densify(v)) for v in (Jp, Jb, Hp, Hb))
        assert np.abs(Jp - Jb).max() < 1e-9
        assert np.abs(Hp - Hb).max() < 1e-10 * np.abs(Hb).max()
        # the control: world b's numbers in a's NLP (the same structure: it is shared)
        other = OCP(b, mesh, role, repair_points=repair)
        assert other.solver is par.solver
        g_other = np.array(par.solver.get_function("nlp_g")(x, other.parameter_vector(repair_weights=weights))).ravel()
        for block in ("clearance", "defects") if b.wind != a.wind else ("clearance",):
            rows = par.rows[block]
            assert np.abs(g_other[rows] - gp[rows]).max() > 1e-3, block
    clear_built()


def test_a_world_planned_on_another_worlds_nlps_is_planned_as_on_its_own(mini, monkeypatch):
    """World b's guide planned on the NLPs built for world a (its first meshes) is the one planned
    on NLPs built for b itself, to the last digit; and the NLP with b's world baked in finds the
    same plan to the solver's tolerance."""
    import planner.ocp as ocp_module
    from planner.ocp import OCP, clear_built
    from planner.roles import GUIDE

    sc, problem = mini
    a, b = _worlds(problem)
    own = guides_on_shared_and_own_nlps(sc, a, b)
    with monkeypatch.context() as m:
        m.setattr(ocp_module.worlds, "supports", lambda problem: False)
        plain = OCP(b, own.mesh, GUIDE)
    assert plain.symbolic_world is None
    lbx, ubx = plain.bounds(sc.start, sc.runway)
    ref = plain.solve(lbx, ubx, (own.X, own.U, own.tf))
    assert ref.success and ref.cost == pytest.approx(own.cost, rel=1e-5)
    clear_built()


def test_a_dem_planned_on_another_dems_nlps_is_planned_as_on_its_own(mini, monkeypatch):
    """A guide over a DEM planned on the NLPs built for another DEM of the same grid (another hill)
    is the one planned on NLPs built for it, to the last digit; and from that plan, its final mesh's
    NLP with the DEM's spline parameters and the one with it baked in (CasADi's bspline interpolant)
    find the same optimum (the guide's own last solve had repair points: these have none)."""
    import planner.ocp as ocp_module
    from planner.ocp import OCP, clear_built
    from planner.roles import GUIDE

    sc, problem = mini
    wide = {"x": np.linspace(-16000, 28000, 23), "y": np.linspace(-16000, 22000, 20)}     # the guess's route too
    first = problem(terrain=_dem(height=1400.0, east=5000.0, **wide))
    second = problem(terrain=_dem(**wide))
    own = guides_on_shared_and_own_nlps(sc, first, second)
    par = OCP(second, own.mesh, GUIDE)
    with monkeypatch.context() as m:
        m.setattr(ocp_module.worlds, "grid", lambda problem, parametric: False)
        plain = OCP(second, own.mesh, GUIDE)
    assert par.symbolic_world.grid is not None and plain.symbolic_world.grid is None
    lbx, ubx = plain.bounds(sc.start, sc.runway)
    a, b = (o.solve(lbx, ubx, (own.X, own.U, own.tf)) for o in (par, plain))
    assert a.success and b.success and a.cost == pytest.approx(own.cost, rel=1e-3)
    assert a.cost == pytest.approx(b.cost, rel=1e-9) and np.abs(a.X - b.X).max() < 1e-3
    clear_built()


def test_a_world_of_another_structure_builds_its_own_nlp(mini):
    """Numbers are parameters; structure is not: another peak count, a calm, steady or sheared
    wind, no clearance required, or a DEM each build their own NLP; the same structure with other
    numbers shares it (over one DEM, another runway's clearance and another wind too; an evenly
    spaced DEM's spline is parameters, so another DEM on a grid of its shape shares it, and a DEM
    of another shape, another outside policy, or on an uneven grid, builds its own)."""
    from planner.collocation import Mesh
    from planner.disturbances import Wind
    from planner.ocp import OCP, builds_so_far, clear_built
    from planner.roles import SEGMENT
    from planner.terrain import Clearance, GaussianTerrain, GridTerrain, Peak

    _, problem = mini
    a, b = _worlds(problem)
    mesh = Mesh.uniform(1, 5)
    clear_built()

    def builds(p):
        n = builds_so_far()
        OCP(p, mesh, SEGMENT)
        return builds_so_far() - n

    assert builds(a) == 1 and builds(b) == 0 and builds(a) == 0
    one_peak = dataclasses.replace(a, terrain=GaussianTerrain(a.terrain.peaks[:1]))
    assert builds(one_peak) == 1
    three = dataclasses.replace(a, terrain=GaussianTerrain((*a.terrain.peaks, Peak(9000, 1000, 800, 700, 700))))
    assert builds(three) == 1
    assert builds(dataclasses.replace(a, wind=None)) == 1
    assert builds(dataclasses.replace(a, wind=Wind(speed_mps=3.0, from_deg=10.0))) == 1         # steady
    assert builds(dataclasses.replace(a, wind=Wind(speed_mps=6.0, from_deg=300.0))) == 0
    assert builds(dataclasses.replace(a, clearance=Clearance(0.0, (12000.0, 6000.0), 6000.0))) == 1
    dem = _dem()
    on_dem = dataclasses.replace(a, terrain=dem)
    assert builds(on_dem) == 1 and builds(on_dem) == 0
    assert builds(dataclasses.replace(b, terrain=dem)) == 0           # another runway, clearance and wind
    assert builds(dataclasses.replace(a, terrain=GridTerrain(dem.x + 500.0, 2 * dem.y, dem.z + 1.0))) == 0
    assert builds(dataclasses.replace(a, terrain=_dem(y=np.linspace(-2000, 10000, 9)))) == 1        # a grid's shape
    assert builds(dataclasses.replace(a, terrain=dem.with_outside("sea-level"))) == 1
    uneven = _dem(x=UNEVEN_X)
    assert builds(dataclasses.replace(a, terrain=uneven)) == 1 and builds(dataclasses.replace(b, terrain=uneven)) == 0
    assert builds(dataclasses.replace(a, terrain=GridTerrain(uneven.x, uneven.y, uneven.z + 1.0))) == 1   # by itself
    clear_built()
