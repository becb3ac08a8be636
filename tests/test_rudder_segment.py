"""One rudder segment jammed (issue 13 item 3: every failure the model has): the upper or the lower
rudder alone jammed, the other still working. Each has its shipped slice table, the one a scenario of
that kind gets; a jam of -d is answered as the mirror image of +d (both segments lie on the
centreline), tested against real trims of the -d case; what the table calls inside, the impaired
aircraft trims (the independent truth). A control reserve no table learned is refused, naming what is
shipped."""
from __future__ import annotations

import numpy as np
import pytest

from envelope.estimator import EstimatorError, load_shipped
from models.limits import CONTROL_RESERVE
from models.units import DEG
from tests.table_checks import assert_mirror_image, reserved_members, well_inside


SEGMENTS = ("rudder-upper", "rudder-lower")


@pytest.fixture(scope="module", params=SEGMENTS)
def segment(request):
    return request.param, load_shipped(CONTROL_RESERVE, request.param)


def test_the_scenario_kind_picks_the_table_and_another_reserve_is_refused(segment, tmp_path):
    from planner.plan import load_estimator
    from planner.scenario import Scenario

    kind, est = segment
    assert est.kind == kind and est.is_table and est.mirrors
    assert est.degree_range == (0.0, 25.0) and est.control_reserve == CONTROL_RESERVE
    assert load_estimator(Scenario.load(f"scenarios/{kind}.toml")).kind == kind
    reserve = tmp_path / "reserve.toml"                  # a control reserve no table of this kind learned
    text = open(f"scenarios/{kind}.toml").read()
    reserve.write_text(text.replace("[planner]\n", "[planner]\ncontrol_reserve = 0.3\n"))
    with pytest.raises(EstimatorError, match=f"no shipped estimator covers {kind} failures.*{kind} jams"):
        load_estimator(Scenario.load(reserve))


def test_a_negative_jam_is_the_mirror_image(segment):
    assert_mirror_image(segment[1], 3000.0, -2 * DEG, 6.9)


@pytest.mark.parametrize("jam_deg", [6.9, -6.9])
def test_inside_the_table_the_aircraft_trims_with_its_reserve(segment, trimmer, jam_deg):
    """At 6.9 deg (between the table's jams) and its mirror -6.9 deg, at 3500 m and -2.5 deg (between
    its slices): manoeuvres well inside the conservative envelope trim the aircraft with that rudder
    segment at the jam as reserved-MFE members. Negative controls: a manoeuvre far outside (fast, in a
    tight turn against the jam) does not trim so; the same manoeuvres asked of a 25 deg jam, where the
    table has far less envelope, do not all trim so."""
    kind, est = segment
    h, g = 3500.0, -2.5 * DEG
    V, P = well_inside(est.conservative(), h, g, jam_deg)
    far = (95.0, np.sign(jam_deg) * 15 * DEG)
    inside = reserved_members(trimmer, f"{kind}-jam:{jam_deg}", h, g, np.r_[V, far[0]], np.r_[P, far[1]])
    assert inside[:-1].all() and not inside[-1]
    assert not reserved_members(trimmer, f"{kind}-jam:{25.0 * np.sign(jam_deg)}", h, g, V, P).all()
