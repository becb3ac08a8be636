"""The first command alone: a scenario's hold flown from the failure in turbulence, no plan.

    python benchmarks/bench_hold.py --scenario OUT/scenarios/case-00000.toml [--level light]
        [--scale 0.1] [--seeds 4] [--seconds 30] [--on-trim]

Before t = 0 the aircraft is trimmed, unimpaired, at the scenario's start; at t = 0 the failure
happens and the tracking controller (planner.closedloop) flies the hold the main job chooses first
(planner.inflight.first_command), as the main job does while its first plan is computed, but for
``--seconds`` and with no plan after it. The Dryden gusts' standard deviations are those of
``--level`` times ``--scale`` (scale lengths unchanged); no dispersion. ``--on-trim`` starts on the
hold's own trim instead (no failure transient). Each seed is a flight; one departs where its bank
passes 30 deg. docs/failures.md used it on the damage campaign's case 0 (the vertical tail off).
The last line is: level=<l> scale=<k> departed=<n> of=<seeds>
"""
from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from envelope.trim import Trimmer
from models.aircraft import load as load_aircraft
from planner import inflight
from planner.closedloop import ClosedLoop, Schedule
from planner.disturbances import LEVELS, Turbulence
from planner.plan import load_estimator, planning_estimator
from planner.scenario import Scenario

DEPARTED_PHI_DEG = 30.0          # the main job's bank limit for the GTM (models.limits)


@dataclasses.dataclass(frozen=True)
class ScaledTurbulence(Turbulence):
    """Dryden turbulence of ``level`` with its intensities times ``scale``."""

    scale: float = 1.0

    def parameters(self, h: float, n: float) -> tuple[float, ...]:
        p = super().parameters(h, n)
        return tuple(self.scale * v for v in p[:3]) + tuple(p[3:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--level", default="light", choices=[lv for lv in LEVELS if lv != "none"])
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--on-trim", action="store_true")
    args = ap.parse_args(argv)
    if args.scale < 0 or args.seeds < 1 or args.seconds <= 0:
        ap.error("--scale must be >= 0, --seeds >= 1 and --seconds > 0")
    sc = Scenario.load(args.scenario)
    ac = load_aircraft(sc.aircraft)
    trimmer = Trimmer(ac, sc.failure(planned=True), jit=False)
    pre = Trimmer(ac, "none", jit=False).trim(sc.start.h, sc.V0, sc.gamma0, sc.turn_rate0)
    g_pre = np.array([pre.elevator, pre.aileron, pre.rudder, pre.throttle])
    x8_pre = [pre.V, pre.alpha, pre.beta, pre.p, pre.q, pre.r, pre.phi, pre.theta]
    _, lead = inflight.first_plan_lead_s(sc)
    hold = inflight.first_command(sc, planning_estimator(sc, load_estimator(sc)), trimmer, lead)
    hist = inflight._helix_histories(trimmer, hold, sc.start, 0.0, args.seconds + 30.0, sc.wind)
    sched = Schedule.from_histories(trimmer, hist)
    print(f"{args.scenario}: hold {hold.V:.1f} m/s, gamma {np.rad2deg(hold.gamma):.2f} deg, "
          f"{np.rad2deg(hold.psidot):.2f} deg/s; {args.level} turbulence x {args.scale:g}")
    departed = 0
    for k in range(args.seeds):
        turb = ScaledTurbulence(args.level, sc.flight.seed + k, sc.turbulence.scaling, scale=args.scale)
        loop = ClosedLoop(ac, sc.failure(), sc.wind, turb, terrain=sc.terrain)
        if args.on_trim:
            x8 = [hist.V[0], hist.alpha[0], hist.beta[0], hist.p[0], hist.q[0], hist.r[0], hist.phi[0],
                  hist.theta[0]]
            state = loop.trimmed_state(0.0, sc.start.x, sc.start.y, sc.start.h, sc.start.psi, x8, sched.g[0])
        else:
            state = loop.trimmed_state(0.0, sc.start.x, sc.start.y, sc.start.h, sc.start.psi, x8_pre, g_pre,
                                       jam_now=loop.jam_segments_at(g_pre))
        S = loop.fly(state, sched, args.seconds, np.random.default_rng(sc.flight.seed + k))
        phi = np.rad2deg(np.abs(np.angle(np.exp(1j * S[:, 1 + 9]))))
        past = np.nonzero(~(phi <= DEPARTED_PHI_DEG))[0]          # a NaN counts as past
        departed += bool(past.size)
        print(f"  seed {k}: " + (f"departed at {S[past[0], 0]:.2f} s" if past.size else
                                  f"held, bank to {np.nanmax(phi):.1f} deg"))
    print(f"level={args.level} scale={args.scale:g} departed={departed} of={args.seeds}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
