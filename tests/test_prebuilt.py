"""Solvers built before the failure (issue 12): every NLP of the planner bakes in the world and
the envelope's structure only; the failure's envelope (its spline data), transition limits and
speed floor are given at solve time. So a solver built for one failure, before another happens,
is the one the other's plan uses, and its plan is the plan of a solver built after it."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.test_planner import MINI


@pytest.fixture(scope="module")
def two_failures():
    """A 10 deg jam's problem and a 14 deg jam's, in the same world (one scenario's terrain,
    clearance and wind objects)."""
    from envelope.estimator import Estimator
    from planner.plan import envelope_for, problem_for
    from planner.scenario import Scenario

    sc = Scenario.from_dict(MINI)
    est = Estimator.load().conservative()
    first, _, _ = problem_for(sc, est)
    other = Scenario.from_dict({**MINI, "failure": {"kind": "rudder", "degree_deg": 14.0}})
    second, _, _ = problem_for(replace(other, terrain=sc.terrain, clearance=sc.clearance, wind=sc.wind), est,
                               envelope_for(other, est))
    return sc, first, second


def _guide(problem, sc):
    from planner.piecewise import Piecewise

    meshes = Piecewise(problem).guide.meshes
    return meshes.solve_mesh(meshes.mesh(20), sc.start, sc.runway, _guess(problem, sc))[0]


def _guess(problem, sc):
    from planner.guess import first_guess

    return first_guess(problem, sc.start, sc.runway, sc.V0)


def test_a_solver_built_before_the_failure_plans_as_one_built_after(two_failures):
    """The 14 deg jam planned on the 20-node guide mesh with a solver built for the 10 deg jam
    (before it) needs no new build and gives the plan of a solver built for it, to the bit.
    Negative control: the same solver given the 10 deg jam's envelope plans another path (the
    data are used, not ignored)."""
    import planner.ocp as ocp

    sc, first, second = two_failures
    ocp.clear_built()
    after = _guide(second, sc)                               # built for the 14 deg jam itself
    ocp.clear_built()
    _guide(first, sc)                                        # built before it, for the 10 deg jam
    n = ocp.builds_so_far()
    before = _guide(second, sc)
    assert ocp.builds_so_far() == n                          # no NLP built for the second failure
    assert after.success and before.success
    assert np.array_equal(before.X, after.X) and np.array_equal(before.U, after.U) and before.tf == after.tf
    other = _guide(first, sc)
    assert np.abs(other.U - before.U).max() > 1e-3


def test_a_changed_formulation_builds_its_own_solver(two_failures):
    """An NLP whose structure differs (the envelope's margin, baked into its rows; or the world's
    clearance) is never served by another's solver: a new one is built. Control: the same
    structure, and an equal copy of its world, are found built."""
    import planner.ocp as ocp
    from planner.collocation import Mesh
    from planner.envelope_constraint import EnvelopeConstraint
    from planner.roles import GUIDE

    sc, first, _ = two_failures
    mesh = Mesh.uniform(5, 4)
    ocp.OCP(first, mesh, GUIDE)
    n = ocp.builds_so_far()
    ocp.OCP(first, mesh, GUIDE)
    assert ocp.builds_so_far() == n
    wider = replace(first, envelope=EnvelopeConstraint(first.envelope.envelope, margin=first.envelope.margin + 0.01))
    ocp.OCP(wider, mesh, GUIDE)
    assert ocp.builds_so_far() == n + 1
    same = replace(first, clearance=replace(first.clearance))   # an equal copy of the world: found built
    ocp.OCP(same, mesh, GUIDE)
    assert ocp.builds_so_far() == n + 1
    moved = replace(first, clearance=replace(first.clearance, h_cl=first.clearance.h_cl + 1.0))   # another world
    ocp.OCP(moved, mesh, GUIDE)
    assert ocp.builds_so_far() == n + 2
