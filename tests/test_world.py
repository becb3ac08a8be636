"""The world's numbers as NLP parameters (planner.world, issue 12 item 1): a Max-Set-of-Gaussians
world's peaks, clearance, runway, wind and tracking buffer. Checked against the NLP that bakes
the world in (CasADi's own constants and derivatives), and by planning one world on NLPs built
for another."""
from __future__ import annotations

import dataclasses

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


def _dem():
    from planner.terrain import GridTerrain

    x, y = np.linspace(-2000, 16000, 10), np.linspace(-2000, 10000, 8)
    return GridTerrain(x, y, 900.0 * np.exp(-((x[:, None] - 6000) / 3000) ** 2 - ((y[None, :] - 3000) / 3000) ** 2))


def _values(ocp, x, lam):
    """g, its Jacobian and the Hessian of the Lagrangian at the scaled point x."""
    f = [ocp.solver.get_function(k) for k in ("nlp_g", "nlp_jac_g", "nlp_hess_l")]
    p = ocp.parameter_vector()
    return np.array(f[0](x, p)).ravel(), f[1](x, p)[1], f[2](x, p, 1.0, lam)


def test_the_parametric_world_is_the_baked_world(mini, monkeypatch):
    """The NLP with the world's numbers as parameters and the one with them baked in (both with
    the envelope's data parameters): constraints, Jacobian and Hessian of the Lagrangian equal, with
    equal sparsity, on a flown segment (tracking buffer, lateral buffer, safe tail in the wind) and a
    guide, and on a segment over a DEM (its spline baked in, its clearance and wind parameters).
    Negative control: the same NLP filled with another world's numbers gives other clearance rows
    and other dynamics (the wind)."""
    import planner.ocp as ocp_module
    from planner.collocation import Mesh
    from planner.ocp import OCP, clear_built
    from planner.roles import GUIDE, SEGMENT
    from tests.test_prebuilt import _point

    _, problem = mini
    a, b = _worlds(problem)
    dem = _dem()
    rng = np.random.default_rng(11)
    cases = ((a, b, SEGMENT, Mesh.uniform(2, 5), 1 + 2 * 5), (a, b, GUIDE, Mesh.uniform(5, 4), 1 + 2 * 5),
             (dataclasses.replace(a, terrain=dem), dataclasses.replace(b, terrain=dem), SEGMENT, Mesh.uniform(2, 5), 0))
    for a, b, role, mesh, shape in cases:
        clear_built()
        par = OCP(a, mesh, role)
        assert par.symbolic_world is not None and par.world_values.size == shape + 4 + 4 + 1
        with monkeypatch.context() as m:
            m.setattr(ocp_module.worlds, "supports", lambda problem: False)
            baked = OCP(a, mesh, role)
        assert baked.symbolic_world is None and baked.parametric is not None
        x = _point(par, rng)
        lam = rng.normal(size=len(par.lbg))
        (gp, Jp, Hp), (gb, Jb, Hb) = _values(par, x, lam), _values(baked, x, lam)
        assert np.abs(gp - gb).max() < 1e-12
        assert Jp.sparsity() == Jb.sparsity() and Hp.sparsity() == Hb.sparsity()
        assert np.abs(np.array(Jp.nonzeros()) - np.array(Jb.nonzeros())).max() < 1e-9
        scale = np.abs(np.array(Hb.nonzeros())).max()
        assert np.abs(np.array(Hp.nonzeros()) - np.array(Hb.nonzeros())).max() < 1e-11 * scale
        # the control: world b's numbers in a's NLP (the same structure: it is shared)
        other = OCP(b, mesh, role)
        assert other.solver is par.solver
        g_other = np.array(par.solver.get_function("nlp_g")(x, other.parameter_vector())).ravel()
        for block in ("clearance", "defects"):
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


def test_a_world_of_another_structure_builds_its_own_nlp(mini):
    """Numbers are parameters; structure is not: another peak count, a calm, steady or sheared
    wind, no clearance required, or a DEM each build their own NLP; the same structure with other
    numbers shares it (over one DEM, another runway's clearance and another wind too)."""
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
    assert builds(dataclasses.replace(a, terrain=GridTerrain(dem.x, dem.y, dem.z + 1.0))) == 1   # a DEM keys by itself
    clear_built()
