"""Neural envelope estimator (paper §II.B): one small network per boundary point.

Network k maps (h, gamma, failure degree) to boundary point k's (V, psidot); network K (one
more) maps them to the slice's normalised area, which says whether the slice exists. A failure
with no degree to interpolate (NASA's damage cases) is answered instead by a table of its database
slices with the same interface (:class:`envelope.slices.SliceTable`, ``slices.npz``). All
K + 1 networks are packed with a leading network axis (tanh MLPs, 3 -> H -> H -> 2) so that
they train and evaluate together. Inputs and outputs are normalised to [-1, 1] from the
database's ranges. Inference needs numpy only; :meth:`Estimator.casadi` builds the same
function as a CasADi expression for the planner.

    est = Estimator.load()                    # the shipped default (rudder jam, 15 % control reserve)
    env = est.envelope(12.5)                  # every (h, gamma) slice, milliseconds
    env.contains(h, V, gamma, psidot)         # vectorised membership
"""
from __future__ import annotations

import json
import pickle
import zipfile
from dataclasses import dataclass, replace
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np
import shapely            # imported with the estimator, before any failure: it takes 0.1-0.2 s

DEFAULT_DIR = "reserved"             # package data: envelope/estimator_data/reserved/, the envelope with
                                     # the default control reserve (models.limits); plain/ is the plain MFE
EMPTY_AREA = 0.01                    # a slice whose predicted normalised area is below this is empty
META_KEYS = ("K", "hidden", "input_lo", "input_hi", "V_range", "psidot_range", "h", "gamma", "train_degrees_deg",
             "kind")


class EstimatorError(ValueError):
    """Bad input to the estimator (NaN, a degree outside the trained range, ...)."""


def default_path() -> Path:
    return Path(str(resources.files("envelope") / "estimator_data" / DEFAULT_DIR))


# jams whose -d is the left-right mirror image of +d (the pair of ailerons: AILR = +d, AILL = -d mirrors to
# AILR = -d, AILL = +d; one rudder segment: both lie on the centreline)
MIRRORED_KINDS = ("rudder", "aileron", "rudder-upper", "rudder-lower")
# Kinds answered by the mirror image of another kind's estimator: the right aileron jammed at d
# (TE down positive, as the left) is the left one jammed at d seen in a mirror, psidot negated; the
# right elevator pair likewise the left one.
MIRROR_IMAGES = {"aileron-right": "aileron-left", "elevator-right": "elevator-left"}


def shipped(aircraft: str = "gtm") -> dict[Path, tuple[str, float]]:
    """Every shipped estimator directory of ``aircraft`` with the (failure kind, control reserve) it learned."""
    root = default_path().parent
    found = {}
    for d in sorted(p for p in root.iterdir() if (p / "meta.json").is_file()):
        try:
            m = json.loads((d / "meta.json").read_text(encoding="utf-8"))
            if str(m.get("aircraft", "gtm")) == aircraft:
                found[d] = (str(m.get("kind", "rudder")), float(m.get("control_reserve", 0.0)))
        except (OSError, ValueError, TypeError, AttributeError):
            continue
    return found


def shipped_path(control_reserve: float, kind: str = "rudder", aircraft: str = "gtm") -> Path:
    """The shipped estimator that learned the ``kind`` failures' envelope of ``aircraft`` with
    ``control_reserve`` (GTM rudder: ``plain`` 0, ``reserved`` 0.15, the default; GTM aileron:
    ``aileron-reserved``; F-16 rudder: ``f16-plain`` 0); refused with the list of what is shipped otherwise."""
    found = shipped(aircraft)
    for d, (k, r) in found.items():
        if k == kind and abs(r - control_reserve) < 1e-9:
            return d
    have = ", ".join(f"{k} {'cases' if k == 'damage' else 'jams'} at control reserve {r:g} ({d.name})"
                     for d, (k, r) in found.items()) or "none"
    raise EstimatorError(f"no shipped estimator covers {kind} failures of the {aircraft} with a control reserve of "
                         f"{control_reserve:g}; shipped: {have} (for the {aircraft}). Plan one of those ([failure] kind, [planner] control_reserve), or "
                         "train one with `python -m envelope.train` on a database of that failure kind and reserve "
                         "and pass it with --estimator")


def load_shipped(control_reserve: float, kind: str = "rudder", aircraft: str = "gtm") -> "Estimator":
    """The shipped estimator of ``kind`` (:func:`shipped_path`), or, for a kind of
    :data:`MIRROR_IMAGES`, the mirror image of its twin's."""
    if kind in MIRROR_IMAGES:
        return Estimator.load(shipped_path(control_reserve, MIRROR_IMAGES[kind], aircraft)).mirror(kind)
    return Estimator.load(shipped_path(control_reserve, kind, aircraft))


@dataclass(frozen=True, eq=False)
class Weights:
    """Packed MLP weights, leading axis = network: W1 (n,3,H), b1 (n,H), W2 (n,H,H), b2 (n,H),
    W3 (n,H,2), b3 (n,2)."""

    W1: np.ndarray
    b1: np.ndarray
    W2: np.ndarray
    b2: np.ndarray
    W3: np.ndarray
    b3: np.ndarray

    @cached_property
    def _f64(self):
        return tuple(np.asarray(a, float) for a in (self.W1, self.b1, self.W2, self.b2, self.W3, self.b3))

    def forward(self, x: np.ndarray) -> np.ndarray:
        """x (m, 3) normalised inputs -> (n, m, 2) normalised outputs, float64 (batched matmul)."""
        W1, b1, W2, b2, W3, b3 = self._f64
        a = np.tanh(x @ W1 + b1[:, None, :])
        a = np.tanh(a @ W2 + b2[:, None, :])
        return a @ W3 + b3[:, None, :]


@dataclass(frozen=True, eq=False)
class Estimator:
    """A trained estimator: weights and the scalings/ranges of its metadata."""

    weights: Weights
    meta: dict
    margin: float = 0.0

    @property
    def K(self) -> int:
        return int(self.meta["K"])

    @property
    def degree_range(self) -> tuple[float, float]:
        d = self.meta["train_degrees_deg"]
        return float(min(d)), float(max(d))

    @property
    def is_table(self) -> bool:
        """Whether it is a slice table (:mod:`envelope.slices`): its degrees are the only ones it answers."""
        return self.meta.get("type") == "slices"

    @classmethod
    def load(cls, path: str | Path | None = None) -> "Estimator":
        """Load ``weights.npz`` (or a slice table's ``slices.npz``) + ``meta.json`` from a directory
        (default: the shipped one)."""
        from envelope import slices

        path = Path(path) if path is not None else default_path()
        try:
            if (path / slices.FILE).is_file():
                w = slices.load(path)
            else:
                with np.load(path / "weights.npz") as z:
                    w = Weights(*(z[k] for k in ("W1", "b1", "W2", "b2", "W3", "b3")))
            meta = json.loads((path / "meta.json").read_text(encoding="utf-8"))
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError) as exc:
            raise EstimatorError(f"cannot load an estimator from {path}: {exc}; train one with "
                                 "`python -m envelope.train --mfe-db data/mfe.h5 --out DIR` (or `make estimator`)") from None
        est = cls(w, meta)
        est._check_consistent(path)
        return est

    def _check_consistent(self, path) -> None:
        """The metadata and the weights must describe the same networks (a meta.json from one
        training beside the weights of another would evaluate to nonsense)."""
        m, w = self.meta, self.weights
        if not isinstance(m, dict):
            raise EstimatorError(f"{path}/meta.json is not a JSON object")
        missing = sorted(set(META_KEYS) - set(m))
        if missing:
            raise EstimatorError(f"{path}/meta.json lacks key(s) {missing}; retrain with `python -m envelope.train`")
        try:
            K, H = int(m["K"]), int(m["hidden"])
            if self.is_table:
                self._check_table(path)
                return
            n = w.W1.shape[0]
            shapes_ok = (w.W1.shape == (n, 3, H) and w.b1.shape == (n, H) and w.W2.shape == (n, H, H)
                         and w.b2.shape == (n, H) and w.W3.shape == (n, H, 2) and w.b3.shape == (n, 2))
            ranges = [np.asarray(m[k], float) for k in ("input_lo", "input_hi", "V_range", "psidot_range")]
            grids = [np.asarray(m[k], float) for k in ("h", "gamma", "train_degrees_deg")]
        except (TypeError, ValueError) as exc:
            raise EstimatorError(f"{path}/meta.json holds a malformed value ({exc})") from None
        if n != K + 1:
            raise EstimatorError(f"{path}: meta.json says K = {K} boundary points ({K + 1} networks) but "
                                 f"weights.npz holds {n} networks; the two files come from different trainings")
        if not shapes_ok:
            raise EstimatorError(f"{path}: weights.npz shapes do not match hidden = {H} in meta.json")
        if not all(np.all(np.isfinite(a)) for a in (*ranges, *grids)) or ranges[0].shape != (3,) \
                or ranges[1].shape != (3,) or np.any(ranges[1] <= ranges[0]) or ranges[2][1] <= ranges[2][0] \
                or ranges[3][1] <= ranges[3][0] or min(len(g) for g in grids) < 1:
            raise EstimatorError(f"{path}/meta.json: input or output ranges are malformed")
        if not all(np.all(np.isfinite(a)) for a in (w.W1, w.b1, w.W2, w.b2, w.W3, w.b3)):
            raise EstimatorError(f"{path}/weights.npz holds NaN or infinite weights")

    def _check_table(self, path) -> None:
        from envelope.slices import SliceTable

        m, t = self.meta, self.weights
        if not isinstance(t, SliceTable):
            raise EstimatorError(f"{path}/meta.json describes a slice table, but {path} holds network weights")
        shape = (len(m["train_degrees_deg"]), len(m["h"]), len(m["gamma"]), int(m["K"]) + 1, 2)
        if t.y.shape != shape or (len(t.degree), len(t.h), len(t.gamma)) != shape[:3]:
            raise EstimatorError(f"{path}: slices.npz holds {t.y.shape}, meta.json describes {shape}; the two "
                                 "files come from different builds")
        if not np.all(np.isfinite(t.y)):
            raise EstimatorError(f"{path}/slices.npz holds NaN or infinite values")
        if t.discrete != (self.kind == "damage"):
            raise EstimatorError(f"{path}: a table of {self.kind} failures must be "
                                 f"{'discrete' if self.kind == 'damage' else 'interpolated in the degree'}")

    @property
    def kind(self) -> str:
        return str(self.meta.get("kind", "rudder"))

    @property
    def aircraft(self) -> str:
        """The aircraft whose envelope it learned (models.aircraft.AIRCRAFT; older estimators: the GTM)."""
        return str(self.meta.get("aircraft", "gtm"))

    def check_aircraft(self, aircraft: str) -> None:
        """Refuse to stand in for another aircraft's envelope."""
        if aircraft != self.aircraft:
            raise EstimatorError(f"the estimator learned the {self.aircraft}'s envelope, the scenario flies the "
                                 f"{aircraft} ([aircraft] name); give an estimator trained on a {aircraft} database")

    @property
    def control_reserve(self) -> float:
        """The control reserve of the envelope it learned (0: the plain MFE; :mod:`envelope.reserve`)."""
        return float(self.meta.get("control_reserve", 0.0))

    def check_reserve(self, control_reserve: float) -> None:
        """Refuse to stand in for an envelope with another control reserve than the one learned."""
        if abs(self.control_reserve - control_reserve) > 1e-9:
            raise EstimatorError(f"the estimator learned the envelope with a control reserve of "
                                 f"{self.control_reserve:g}, the scenario asks {control_reserve:g} "
                                 "([planner] control_reserve); give the estimator trained for it, or change the key")

    def check_covers(self, kind: str, degree: float) -> None:
        """Refuse a failure this estimator was not trained for (its kind, or a degree outside
        the trained range), naming what it covers."""
        lo, hi = self.degree_range
        covered = (f"{self.kind} cases " + ", ".join(f"{d:g}" for d in self.meta["train_degrees_deg"])
                   if self.is_table and self.weights.discrete else
                   f"{self.kind} jams of {-hi if self.mirrors else lo:g} .. {hi:g} deg")
        if kind != self.kind:
            raise EstimatorError(f"this estimator does not cover {kind} failures: it covers {covered} only; "
                                 f"plan a {self.kind} failure, or train an estimator on a {kind} database")
        self._check_degree(np.asarray(degree, float), False)

    def check_start(self, h: float, V: float) -> None:
        """Refuse a start outside the altitudes and airspeeds this estimator has seen: its
        envelope there would be an extrapolation nobody checked."""
        h_lo, h_hi = float(min(self.meta["h"])), float(max(self.meta["h"]))
        v_lo, v_hi = (float(v) for v in self.meta["V_range"])
        if not h_lo <= h <= h_hi:
            raise EstimatorError(f"the start altitude {h:.0f} m is outside the estimator's altitudes {h_lo:.0f} .. "
                                 f"{h_hi:.0f} m; start within them, or train on a database that covers {h:.0f} m")
        if not v_lo <= V <= v_hi:
            raise EstimatorError(f"the start airspeed {V:.1f} m/s is outside every envelope of the database "
                                 f"({v_lo:g} .. {v_hi:g} m/s); give [start] V_mps within it")

    def save(self, path: str | Path) -> None:
        path = Path(path)
        if self.is_table:
            from envelope import slices

            return slices.save(self, path)
        path.mkdir(parents=True, exist_ok=True)
        w = self.weights
        np.savez(path / "weights.npz", W1=w.W1, b1=w.b1, W2=w.W2, b2=w.b2, W3=w.W3, b3=w.b3)
        (path / "meta.json").write_text(json.dumps(self.meta, indent=1, sort_keys=True))

    @property
    def mirror_of(self) -> str | None:
        """The kind whose estimator this one mirrors (:meth:`mirror`), or None."""
        return self.meta.get("mirror_of")

    def mirror(self, kind: str) -> "Estimator":
        """This estimator as the mirror image answering ``kind`` (:data:`MIRROR_IMAGES`): every
        boundary with psidot negated (and its points reversed, so that the polygon keeps its
        orientation)."""
        if MIRROR_IMAGES.get(kind) != self.kind or self.mirror_of is not None:
            raise EstimatorError(f"a {self.kind} estimator is not the mirror image of {kind} failures")
        return Estimator(self.weights, {**self.meta, "kind": kind, "mirror_of": self.kind}, self.margin)

    def margin_at(self, degrees) -> float:
        """The calibrated conservative margin for failures of ``degrees`` [deg] (the largest over
        them): from ``conservative_margin_by_interval`` where the calibration gave one (a table
        calibrated on a held-out database, :func:`envelope.slices.build`: the margin of each interval
        between the table's degrees; a negative jam that mirrors a positive one reads it at its
        magnitude), else the one ``conservative_margin``, whatever the degree."""
        profile = self.meta.get("conservative_margin_by_interval")
        if profile is None:
            return float(self.meta.get("conservative_margin", 0.0))
        d = np.abs(np.ravel(degrees)) if self.mirrors else np.ravel(np.asarray(degrees, float))
        edges, m = np.asarray(profile["edges_deg"], float), np.asarray(profile["margin"], float)
        k = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, len(m) - 1)
        # a degree on an edge between two intervals takes the larger of their margins
        on = np.isclose(d[:, None], edges[None, 1:-1]).any(axis=1)
        k_lo = np.clip(k - 1, 0, len(m) - 1)
        return float(np.max(np.where(on, np.maximum(m[k], m[k_lo]), m[k])))

    def conservative(self, margin: float | None = None, at=None) -> "Estimator":
        """The same estimator with every boundary eroded by ``margin`` (:func:`erode`; in
        coordinates normalised by the database's V and psidot ranges; default: the margin
        calibrated at training time: for the failure degrees ``at`` where the calibration gave one
        per degree, :meth:`margin_at`; without ``at``, the largest, its ``conservative_margin``). A slice
        thinner than twice the margin vanishes."""
        m = (self.margin_at(at) if at is not None else self.meta.get("conservative_margin", 0.0)) \
            if margin is None else margin
        number = isinstance(m, (int, float, np.integer, np.floating)) and not isinstance(m, bool)
        m = float(m) if number else float("nan")
        if not (np.isfinite(m) and m >= 0.0):      # a negative erosion would grow the envelope: a silent false-safe
            raise EstimatorError(f"conservative margin {margin if margin is not None else m!r} is not a finite "
                                 "number >= 0; give the erosion in coordinates normalised by the database's V and "
                                 "psidot ranges (0: the raw boundary)")
        return Estimator(self.weights, self.meta, m)

    # -- normalisation
    def _x(self, h, gamma, degree) -> np.ndarray:
        lo, hi = np.array(self.meta["input_lo"]), np.array(self.meta["input_hi"])
        x = np.column_stack([np.ravel(h), np.ravel(gamma), np.ravel(degree)]).astype(float)
        return 2 * (x - lo) / (hi - lo) - 1

    @property
    def mirrors(self) -> bool:
        """Whether a negative degree is answered by left-right symmetry (see :meth:`boundary`):
        for the rudder and the aileron pair, whose jam at -d is the mirror image of +d, on an
        estimator trained from 0."""
        return self.kind in MIRRORED_KINDS and self.degree_range[0] == 0.0

    def _check_degree(self, degree: float, allow_extrapolation: bool) -> None:
        if not np.all(np.isfinite(degree)):
            raise EstimatorError("failure degree is NaN or infinite; give the jam angle in degrees")
        lo, hi = self.degree_range
        if self.is_table and self.weights.discrete:   # no degree between the cases: another case is another aircraft
            table = np.asarray(self.meta["train_degrees_deg"], float)
            off = ~np.isclose(np.ravel(degree)[:, None], table[None, :], atol=1e-9).any(axis=1)
            if off.any():
                raise EstimatorError(f"{self.kind} {np.ravel(degree)[off][0]:g} is not one of the cases the table "
                                     f"holds ({', '.join(f'{d:g}' for d in table)})")
            return
        degree = np.abs(degree) if self.mirrors else degree
        if not allow_extrapolation and (np.min(degree) < lo - 1e-9 or np.max(degree) > hi + 1e-9):
            raise EstimatorError(f"failure degree {np.ravel(degree)[0]:g} deg is outside the trained range "
                                 f"{'-' + format(hi, 'g') + ' .. ' if self.mirrors else ''}{lo:g} .. {hi:g} deg of "
                                 f"the {self.kind} estimator")

    def boundary(self, h, gamma, degree, allow_extrapolation: bool = False):
        """Boundary points at arbitrary (h [m], gamma [rad], degree [deg]) (broadcast, m points):
        V (m, K) [m/s], psidot (m, K) [rad/s], exists (m,) bool.

        Negative rudder (and aileron-pair) jams by the aircraft's left-right symmetry: the envelope of -d is that
        of +d with psidot negated (and beta, phi and the lateral controls of its trims); the
        points are reversed so that the polygon keeps its orientation. The GTM is symmetric up
        to small terms (SPEC §4: the CG slightly left, Ixy; §5: forced-oscillation tables not
        zero at zero rate): ``tests/test_symmetry.py`` measures them against real trims of -d."""
        h, gamma, degree = np.broadcast_arrays(*(np.asarray(a, float) for a in (h, gamma, degree)))
        if self.mirror_of is not None:
            twin = Estimator(self.weights, {**self.meta, "kind": self.mirror_of, "mirror_of": None}, self.margin)
            V, P, ok = twin.boundary(h, gamma, degree, allow_extrapolation)
            return V[:, ::-1], -P[:, ::-1], ok
        if self.mirrors and np.any(degree < 0):
            neg = (degree < 0).ravel()[:, None]
            V, P, ok = self.boundary(h, gamma, np.abs(degree), allow_extrapolation)
            return np.where(neg, V[:, ::-1], V), np.where(neg, -P[:, ::-1], P), ok
        for name, a in (("h", h), ("gamma", gamma)):
            if not np.all(np.isfinite(a)):
                raise EstimatorError(f"{name} contains NaN or infinity")
        self._check_degree(degree, allow_extrapolation)
        y = self.weights.forward(self._x(h, gamma, degree))         # (K+1, m, 2)
        (v0, v1), (p0, p1) = self.meta["V_range"], self.meta["psidot_range"]
        V = v0 + (y[: self.K, :, 0].T + 1) * (v1 - v0) / 2
        P = p0 + (y[: self.K, :, 1].T + 1) * (p1 - p0) / 2
        area = (y[self.K, :, 0] + 1) / 2
        exists = area > EMPTY_AREA
        if self.margin:             # a slice the area calls empty is not eroded (its points: their mean)
            sV, sP = (v1 - v0), (p1 - p0)
            u, w, kept = erode(V / sV, P / sP, self.margin, only=exists)
            exists &= kept
            V, P = u * sV, w * sP
        return V, P, exists

    def envelope(self, degree: float, allow_extrapolation: bool = False, h=None,
                 uncertainty_deg: float = 0.0) -> "Envelope":
        """The whole envelope of one failure degree on the database's (h, gamma) grid; or at the
        altitudes ``h`` [m] only (the hold needs one: the first command is not kept waiting for
        the erosion of every slice). With ``uncertainty_deg`` > 0, the envelope at every degree
        within that of ``degree``: the intersection of the slices at the degree and at its two
        bounds (kept within the trained range), :class:`Envelope`'s ``also_at``."""
        self._check_degree(np.asarray(degree, float), allow_extrapolation)
        h = np.array(self.meta["h"]) if h is None else np.atleast_1d(np.asarray(h, float))
        g = np.array(self.meta["gamma"])
        also = ()
        if uncertainty_deg > 0:
            lo, hi = self.degree_range
            if self.mirrors:                  # -d by symmetry: the range either side of 0
                lo, hi = -max(abs(lo), abs(hi)), max(abs(lo), abs(hi))
            also = tuple(float(np.clip(degree + s * uncertainty_deg, lo, hi)) for s in (-1.0, 1.0))
        env = Envelope(self, float(degree), h, g, None, None, None, tuple(d for d in also if d != float(degree)))
        H, G = np.meshgrid(h, g, indexing="ij")
        V, P, ok = env.boundary(H.ravel(), G.ravel())
        shape = (len(h), len(g), self.K)
        return replace(env, V=V.reshape(shape), psidot=P.reshape(shape), exists=ok.reshape(shape[:2]))

    # -- CasADi
    def casadi(self):
        """A CasADi Function (h, gamma, degree) -> (V (K,), psidot (K,), area): the same networks."""
        import casadi as ca

        if self.is_table or self.mirror_of is not None or self.margin:
            raise EstimatorError("a slice table, a mirror image or a conservative (eroded) boundary has no "
                                 "CasADi form; the planner uses its envelope's slices (planner.envelope_constraint)")
        hs, gs, ds = ca.SX.sym("h"), ca.SX.sym("gamma"), ca.SX.sym("degree")
        xs = ca.vertcat(hs, gs, ds)
        lo, hi = np.array(self.meta["input_lo"]), np.array(self.meta["input_hi"])
        x = 2 * (xs - lo) / (hi - lo) - 1
        w = self.weights
        W1, W2, W3 = (np.asarray(a, float) for a in (w.W1, w.W2, w.W3))
        outs = []
        for n in range(W1.shape[0]):
            a = ca.tanh(ca.mtimes(W1[n].T, x) + w.b1[n].astype(float))
            a = ca.tanh(ca.mtimes(W2[n].T, a) + w.b2[n].astype(float))
            outs.append(ca.mtimes(W3[n].T, a) + w.b3[n].astype(float))
        (v0, v1), (p0, p1) = self.meta["V_range"], self.meta["psidot_range"]
        V = ca.vertcat(*[v0 + (o[0] + 1) * (v1 - v0) / 2 for o in outs[: self.K]])
        P = ca.vertcat(*[p0 + (o[1] + 1) * (p1 - p0) / 2 for o in outs[: self.K]])
        area = (outs[self.K][0] + 1) / 2
        return ca.Function("envelope_boundary", [hs, gs, ds], [V, P, area], ["h", "gamma", "degree"],
                           ["V", "psidot", "area"])


def erode(u: np.ndarray, w: np.ndarray, margin: float, quad_segs: int = 8, only: np.ndarray | None = None):
    """Polygons (m, K) of normalised coordinates, counter-clockwise -> the same polygons eroded by
    ``margin``, each again K points (m, K) counter-clockwise, and whether anything is left (m,)
    bool (not where the input runs clockwise: the networks turned it inside out). With ``only``
    (m,) bool, the other polygons are not eroded: they come back empty (not kept, their vertices'
    mean), as any polygon does whose erosion leaves nothing.

    The erosion is the set of points of the polygon at least ``margin`` from its boundary (its
    Minkowski difference with a disc), computed by GEOS (vectorised by shapely) to 1 % of the
    margin. Where it splits, the largest part is kept; its exterior ring is resampled at K points
    evenly spaced in arc length, the first the point nearest the input's first vertex (the edges
    between them are its chords, as the networks' own K points are of theirs). Moving each vertex
    inward along its normal instead (this function's predecessor) folds the polygon back on
    itself at noisy vertices and tight corners: loops that cross the polygon, whose insides an
    even-odd test counts as inside the envelope (most slices at a 16 deg rudder jam;
    tests/test_estimator.py).
    The eroded polygon is inside the input, and at convex corners smaller than the normal shift,
    so a margin calibrated with the shift is no less conservative eroded."""
    m, K = u.shape
    xy = np.stack([u, w], axis=-1)
    ccw = 0.5 * (u * np.roll(w, -1, 1) - np.roll(u, -1, 1) * w).sum(1) > 0
    # a clockwise polygon is never kept: it does not go to GEOS (it can be a tangle of dozens of loops
    # that costs 50 ms to erode; each polygon's erosion is its own, so the others' are the same)
    todo = np.flatnonzero(ccw if only is None else ccw & only)
    polys = shapely.polygons(np.concatenate([xy[todo], xy[todo, :1]], axis=1))
    bad = ~shapely.is_valid(polys)                     # a raw polygon that touches itself: its valid parts
    polys[bad] = shapely.make_valid(polys[bad])
    # the polygon less the band of the margin about its boundary. GEOS draws the band's arcs as
    # chords, quad_segs per quarter circle, their vertices on the arc: the band is margin / cos(half
    # a chord's angle) wide, so that the chords keep the margin. GEOS simplifies the line it buffers
    # first (by a fraction of the width): measured, the points kept at least 0.994 of the margin.
    # (A negative buffer of the polygon, five times faster, simplifies it too, and then can keep
    # inside a narrow notch of the polygon.)
    band = shapely.buffer(shapely.boundary(polys), float(margin) / np.cos(np.pi / (4 * quad_segs)),
                          quad_segs=quad_segs)
    eroded = shapely.difference(polys, band)
    parts, owner = shapely.get_parts(eroded, return_index=True)
    owner = todo[owner]
    parts_area = shapely.area(parts)
    best = np.full(m, -1)
    order = np.lexsort((parts_area, owner))            # by owner, then area: the last of each owner is its largest
    best[owner[order]] = order
    kept = (best >= 0) & ccw
    kept[kept] &= (shapely.get_type_id(parts[best[kept]]) == 3) & (parts_area[best[kept]] > 0)
    out = np.repeat(xy.mean(axis=1, keepdims=True), K, axis=1)   # an empty slice: its vertices' mean
    if kept.any():
        out[kept] = _resampled(parts[best[kept]], xy[kept, 0], K)
    return out[..., 0], out[..., 1], kept


def _resampled(polygons: np.ndarray, first: np.ndarray, K: int) -> np.ndarray:
    """Each polygon's exterior ring, counter-clockwise, at K points evenly spaced in arc length, the
    first the ring's point nearest ``first`` (n, 2): (n, K, 2)."""
    ring = shapely.get_exterior_ring(polygons)
    flip = ~shapely.is_ccw(ring)
    ring[flip] = shapely.reverse(ring[flip])
    # each ring on its own row (padded), so that a slice's points depend on that slice alone: on a
    # shared axis they moved by 1e-12 with the batch, which moved paper.toml's touchdown from +16 to
    # +33 m once its hold was chosen from one altitude's slices (tests/test_estimator.py)
    c, ix = shapely.get_coordinates(ring, return_index=True)     # closed rings, flat
    n = np.bincount(ix, minlength=len(ring))
    col = np.arange(len(ix)) - np.repeat(np.cumsum(n) - n, n)
    xy2 = np.zeros((len(ring), n.max(), 2))
    xy2[ix, col] = c
    seg = np.hypot(*np.moveaxis(np.diff(xy2, axis=1), 2, 0)) * (np.arange(1, n.max())[None, :] < n[:, None])
    arc = np.concatenate([np.zeros((len(ring), 1)), np.cumsum(seg, axis=1)], axis=1)   # along each ring
    L = arc[np.arange(len(ring)), n - 1]
    s0 = shapely.line_locate_point(ring, shapely.points(first))
    t = (s0[:, None] + L[:, None] * np.arange(K)[None, :] / K) % L[:, None]
    valid = np.arange(n.max())[None, :] < (n - 1)[:, None]         # segment starts
    jj = ((arc[:, None, :] <= t[:, :, None]) & valid[:, None, :]).sum(axis=2) - 1
    jj = np.clip(jj, 0, (n - 2)[:, None])
    a0, a1 = np.take_along_axis(arc, jj, 1), np.take_along_axis(arc, jj + 1, 1)
    f = np.clip((t - a0) / np.maximum(a1 - a0, 1e-300), 0.0, 1.0)[..., None]
    p0 = np.take_along_axis(xy2, jj[..., None].repeat(2, 2), 1)
    p1 = np.take_along_axis(xy2, (jj + 1)[..., None].repeat(2, 2), 1)
    return p0 + f * (p1 - p0)


def intersect(polygons: list[tuple[np.ndarray, np.ndarray, np.ndarray]]):
    """Slices at several failure degrees, each (u, w (m, K) normalised coordinates counter-clockwise,
    exists (m,) bool) -> their intersection slice by slice (u, w (m, K), exists (m,)): what lies
    inside the slice at every degree. Where it splits, the largest part is kept, resampled as
    :func:`erode` resamples, from the point nearest the first degree's first vertex; a slice
    missing at any degree (or running clockwise at one) is empty (its first polygon's vertices' mean)."""
    u0, w0, _ = polygons[0]
    m, K = u0.shape
    ok = np.logical_and.reduce([e for _, _, e in polygons])
    for u, w, _ in polygons:
        ok &= 0.5 * (u * np.roll(w, -1, 1) - np.roll(u, -1, 1) * w).sum(1) > 0
    todo = np.flatnonzero(ok)
    common = None
    for u, w, _ in polygons:
        xy = np.stack([u[todo], w[todo]], axis=-1)
        p = shapely.polygons(np.concatenate([xy, xy[:, :1]], axis=1))
        bad = ~shapely.is_valid(p)
        p[bad] = shapely.make_valid(p[bad])
        common = p if common is None else shapely.intersection(common, p)
    xy0 = np.stack([u0, w0], axis=-1)
    out = np.repeat(xy0.mean(axis=1, keepdims=True), K, axis=1)
    kept = np.zeros(m, bool)
    if len(todo):
        parts, owner = shapely.get_parts(common, return_index=True)
        owner = todo[owner]
        area = np.where(shapely.get_type_id(parts) == 3, shapely.area(parts), 0.0)
        best = np.full(m, -1)
        order = np.lexsort((area, owner))              # the last of each owner is its largest
        best[owner[order]] = order
        kept = best >= 0
        kept[kept] &= area[best[kept]] > 0
        if kept.any():
            out[kept] = _resampled(parts[best[kept]], xy0[kept, 0], K)
    return out[..., 0], out[..., 1], kept


def _inside(V, P, bV, bP) -> np.ndarray:
    """Point-in-polygon (even-odd) for m points against m polygons of K vertices."""
    x, y = V[:, None], P[:, None]
    x0, y0 = bV, bP
    x1, y1 = np.roll(bV, -1, axis=1), np.roll(bP, -1, axis=1)
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (crosses & (x < xc)).sum(axis=1) % 2 == 1


@dataclass(frozen=True, eq=False)
class Envelope:
    """The estimated envelope of one failure degree: boundaries on the (h, gamma) grid,
    V, psidot (nh, ng, K) [m/s, rad/s]; exists (nh, ng). Where the estimate is uncertain,
    ``also_at`` holds further degrees [deg] (its bounds: :meth:`Estimator.envelope`), and the
    envelope is what lies inside the estimate at every one of them."""

    estimator: Estimator
    degree: float
    h: np.ndarray
    gamma: np.ndarray
    V: np.ndarray
    psidot: np.ndarray
    exists: np.ndarray
    also_at: tuple[float, ...] = ()

    @property
    def degrees(self) -> tuple[float, ...]:
        """Every degree the envelope holds at: its own first."""
        return (self.degree, *self.also_at)

    @property
    def described(self) -> str:
        """How a message names it: "the estimated envelope", and where it holds at several degrees, which."""
        if not self.also_at:
            return "the estimated envelope"
        return (f"the estimated envelope of every degree from {min(self.degrees):g} to {max(self.degrees):g} deg "
                f"(the estimate, {self.degree:g} deg, and its uncertainty: [planner] estimate_uncertainty_deg)")

    def boundary(self, h, gamma):
        """The boundary at arbitrary (h [m], gamma [rad]) (broadcast, m points): V (m, K) [m/s],
        psidot (m, K) [rad/s], exists (m,): the estimator's at the degree, or where ``also_at`` is
        given the intersection of its slices at every degree (:func:`intersect`)."""
        h, gamma = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, float)) for a in (h, gamma)))
        out = [self.estimator.boundary(h, gamma, np.full(h.shape, d), True) for d in self.degrees]
        if len(out) == 1:
            return out[0]
        (v0, v1), (p0, p1) = self.estimator.meta["V_range"], self.estimator.meta["psidot_range"]
        sV, sP = v1 - v0, p1 - p0
        u, w, ok = intersect([(V / sV, P / sP, e) for V, P, e in out])
        return u * sV, w * sP, ok

    def contains(self, h, V, gamma, psidot) -> np.ndarray:
        """Vectorised membership of manoeuvres (SI) in the estimated envelope; the boundary at
        each point's own (h, gamma) is evaluated by the networks (no grid interpolation). Where the
        envelope holds at several degrees, a member is inside the estimate at every one."""
        h, V, gamma, psidot = np.broadcast_arrays(*(np.asarray(a, float) for a in (h, V, gamma, psidot)))
        if not all(np.all(np.isfinite(a)) for a in (h, V, gamma, psidot)):
            raise EstimatorError("manoeuvre contains NaN or infinity")
        shape = h.shape
        hg, at = np.unique(np.column_stack([h.ravel(), gamma.ravel()]), axis=0, return_inverse=True)
        at = at.ravel()                                  # each (h, gamma) slice evaluated (and eroded) once
        inside = np.ones(h.size, bool)
        for d in self.degrees:
            bV, bP, ok = self.estimator.boundary(hg[:, 0], hg[:, 1], np.full(len(hg), d), True)
            inside &= _inside(V.ravel(), psidot.ravel(), bV[at], bP[at]) & ok[at]
        inside &= (h.ravel() >= self.h[0]) & (h.ravel() <= self.h[-1])
        inside &= (gamma.ravel() >= self.gamma[0] - 1e-12) & (gamma.ravel() <= self.gamma[-1] + 1e-12)
        return inside.reshape(shape)

    def limits(self) -> dict[str, np.ndarray]:
        """Per (h, gamma) slice: V_min, V_max [m/s], psidot_min, psidot_max [rad/s] (NaN where empty)."""
        nan = np.where(self.exists, 1.0, np.nan)
        return {"V_min": self.V.min(axis=2) * nan, "V_max": self.V.max(axis=2) * nan,
                "psidot_min": self.psidot.min(axis=2) * nan, "psidot_max": self.psidot.max(axis=2) * nan}
