"""The MFE database on disk: HDF5 with a netCDF-4 compatible layout (readable by h5py, and by
``xarray.open_dataset(path, engine="h5netcdf")``).

Dimensions (each a dimension scale): ``failure`` (index; ``failure_label`` and
``failure_degree_deg`` name it), ``h`` [m], ``gamma`` [rad], ``psidot`` [rad/s], ``V`` [m/s],
``mode`` (eigenvalue index), ``k`` (boundary point). Every trim output is a variable over
(failure, h, gamma, psidot, V), SI units in its ``units`` attribute; status codes and flags are
documented with CF ``flag_values``/``flag_masks`` and ``flag_meanings``. Boundaries are over
(failure, h, gamma, k). Root attributes: the resolved config, project version and git
revision, the aero database's sha256, the creation time and a digest of the whole content.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

from envelope import boundary
from envelope.membership import in_mfe, keeps
from envelope.trim import STATUS_NAMES, VIOLATION_NAMES

FORMAT = "mfeplan-mfe/2"        # /2: control reserve (travel_left_*, in_reserved_mfe, reserved_boundary_*)
STATE_VARS = (("V_trim", 0, "m s-1"), ("alpha", 1, "rad"), ("beta", 2, "rad"), ("p", 3, "rad s-1"),
              ("q", 4, "rad s-1"), ("r", 5, "rad s-1"), ("phi", 6, "rad"), ("theta", 7, "rad"))
CONTROL_VARS = (("elevator", 0, "rad"), ("aileron", 1, "rad"), ("rudder", 2, "rad"), ("throttle", 3, "1"))
FLAGS01 = {"stable": "all Re(lambda) < 0.01 1/s (marginal roots count as stable)",
           "marginal": "some |Re(lambda)| < 0.01 1/s",
           "controllable": "full-rank controllability matrix, lost surfaces removed from the inputs (PBH)",
           "in_mfe": "converged, within the SPEC §10 limits, and stable or controllable (paper §II.B)",
           "in_reserved_mfe": "in_mfe, and every working control keeps the control_reserve fraction of its "
                              "flown travel (the aircraft's flown_travel, envelope.reserve)"}
TRAVEL_VARS = tuple(f"travel_left_{c}" for c in ("elevator", "aileron", "rudder", "throttle"))
BOUNDARY_PREFIXES = {"plain": "boundary", "reserved": "reserved_boundary"}
DIMS5 = ("failure", "h", "gamma", "psidot", "V")
REQUIRED = ("failure", "h", "gamma", "psidot", "V", "mode", "k", "failure_label", "failure_degree_deg",
            "alpha", "beta", "phi", "theta", "p", "q", "r", "throttle", "elevator", "aileron", "rudder",
            "residual", "status", "violations", "stable", "marginal", "controllable", "controllability_rank",
            "in_mfe", "eigenvalue_real", "eigenvalue_imag", "boundary_V", "boundary_psidot", "boundary_flags",
            "boundary_islands", "boundary_area", "in_reserved_mfe", *TRAVEL_VARS, "reserved_boundary_V",
            "reserved_boundary_psidot", "reserved_boundary_flags", "reserved_boundary_islands",
            "reserved_boundary_area")


def _git_revision() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                              cwd=Path(__file__).resolve().parent).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mfeplan")
    except PackageNotFoundError:
        return "unknown"


def content_digest(f: h5py.File) -> str:
    """sha256 over every dataset's name, dtype, shape and values (attributes excluded)."""
    h = hashlib.sha256()
    for name in sorted(f.keys()):
        ds = f[name]
        if not isinstance(ds, h5py.Dataset):
            continue
        data = ds[()]
        if data.dtype.kind == "O":
            data = np.array([x.decode() if isinstance(x, bytes) else str(x) for x in data.ravel()])
            raw = "\x00".join(data).encode()
        else:
            raw = np.ascontiguousarray(data).tobytes()
        h.update(f"{name}|{data.dtype.str}|{data.shape}|".encode())
        h.update(raw)
    return h.hexdigest()


def write(out: Path, cfg, results: list[dict]) -> dict:
    """Assemble slab results (in ``tasks`` order: failure-major, then h) into ``out``.

    ``cfg``: the resolved configuration (failures, h_m, gamma, psidot, V_mps, K, to_json()).
    Written to a temporary file and renamed when complete.
    """
    from models.aircraft import provenance
    from models.failures import Failure

    out = Path(out)
    nf, nh = len(cfg.failures), len(cfg.h_m)
    K = cfg.K

    def stack(key):
        a = np.stack([r[key] for r in results])
        return a.reshape((nf, nh) + a.shape[1:])

    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    comp = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
    with h5py.File(tmp, "w") as f:
        def coord(name, data, units, long_name):
            ds = f.create_dataset(name, data=data)
            ds.attrs.update(units=units, long_name=long_name)
            ds.make_scale(name)
            return ds

        scales = {"failure": coord("failure", np.arange(nf, dtype=np.int32), "1", "failure index"),
                  "h": coord("h", np.array(cfg.h_m), "m", "geometric altitude"),
                  "gamma": coord("gamma", np.asarray(cfg.gamma), "rad", "flight-path angle"),
                  "psidot": coord("psidot", np.asarray(cfg.psidot), "rad s-1", "turn rate, > 0 right"),
                  "V": coord("V", np.array(cfg.V_mps), "m s-1", "true airspeed"),
                  "mode": coord("mode", np.arange(8, dtype=np.int8), "1", "eigenvalue index"),
                  "k": coord("k", np.arange(K, dtype=np.int16), "1", "boundary point, counter-clockwise")}

        def var(name, data, dims, units, long_name, **attrs):
            chunks = None
            if data.ndim >= 5:
                chunks = (1, 1) + data.shape[2:]
            ds = f.create_dataset(name, data=data, chunks=chunks, **(comp if data.ndim >= 3 else {}))
            ds.attrs.update(units=units, long_name=long_name, **attrs)
            for i, d in enumerate(dims):
                ds.dims[i].attach_scale(scales[d])
            return ds

        labels = np.array(cfg.failures, dtype=object)
        ds = f.create_dataset("failure_label", data=labels, dtype=h5py.string_dtype())
        ds.attrs.update(units="1", long_name="failure as models.failures text ('none' = unimpaired)")
        ds.dims[0].attach_scale(scales["failure"])
        deg = np.array([Failure.parse(lb).degree_deg for lb in cfg.failures])
        if getattr(cfg, "kind", "rudder") == "damage":          # NASA's case numbers (SPEC §11), not angles
            var("failure_degree_deg", deg, ("failure",), "1", "damage case number; NaN for the unimpaired aircraft")
        else:
            var("failure_degree_deg", deg, ("failure",), "degree", "jam angle; NaN for the unimpaired aircraft")
        x8, g = stack("x8"), stack("g")
        for name, j, units in STATE_VARS[1:]:
            var(name, x8[..., j], DIMS5, units, name)
        for name, j, units in CONTROL_VARS:
            var(name, g[..., j], DIMS5, units, f"{name} (grouped command; jam value where lost)")
        tl = stack("travel_left")
        for j, name in enumerate(TRAVEL_VARS):
            var(name, tl[..., j], DIMS5, "1", f"{name[12:]} travel left to the nearer flown stop, as a fraction "
                "of its full travel (SPEC §12; NaN: lost group or not converged)")
        var("residual", stack("residual"), DIMS5, "s-1", "max |scaled trim residual|")
        var("status", stack("status").astype(np.int8), DIMS5, "1", "trim status",
            flag_values=np.array(list(STATUS_NAMES), np.int8),
            flag_meanings=" ".join(v.replace(" ", "_") for v in STATUS_NAMES.values()))
        var("violations", stack("violations").astype(np.int16), DIMS5, "1", "violated SPEC §10 limits",
            flag_masks=np.array([1 << i for i in range(len(VIOLATION_NAMES))], np.int16),
            flag_meanings=" ".join(VIOLATION_NAMES))
        for name, text in FLAGS01.items():
            var(name, stack(name).astype(np.int8), DIMS5, "1", text, flag_values=np.array([0, 1], np.int8),
                flag_meanings="false true")
        var("controllability_rank", stack("controllability_rank").astype(np.int8), DIMS5, "1",
            "rank of the controllability matrix (8 = full)")
        var("iterations", stack("iterations").astype(np.int16), DIMS5, "1", "solver iterations")
        eig = stack("eigenvalues")
        var("eigenvalue_real", eig.real.astype(np.float32), DIMS5 + ("mode",), "s-1",
            "Re of the eigenvalues of the 8-state linearisation (central differences)")
        var("eigenvalue_imag", eig.imag.astype(np.float32), DIMS5 + ("mode",), "s-1", "Im of the eigenvalues")
        bd = ("failure", "h", "gamma", "k")
        for pre, what in (("boundary", "MFE"), ("reserved_boundary", "reserved MFE")):
            var(f"{pre}_V", stack(f"{pre}_V"), bd, "m s-1", f"{what} slice boundary, true airspeed")
            var(f"{pre}_psidot", stack(f"{pre}_psidot"), bd, "rad s-1", f"{what} slice boundary, turn rate")
            var(f"{pre}_flags", stack(f"{pre}_flags").astype(np.int8), bd[:3], "1", f"{what} boundary flags",
                flag_masks=np.array(list(boundary.FLAG_NAMES), np.int8),
                flag_meanings=" ".join(v.replace(" ", "_") for v in boundary.FLAG_NAMES.values()))
            var(f"{pre}_islands", stack(f"{pre}_islands").astype(np.int16), bd[:3], "1", f"separate {what} regions")
            var(f"{pre}_area", stack(f"{pre}_area"), bd[:3], "m s-1 rad s-1", f"area of the {what} boundary region")
        in_mfe = int(stack("in_mfe").sum())
        f.attrs.update(format=FORMAT, **provenance(getattr(cfg, "aircraft", "gtm")),
                       config=cfg.to_json(), mfeplan_version=_version(), git_revision=_git_revision(),
                       created_utc=datetime.now(timezone.utc).isoformat(),
                       trims=int(cfg.n_trims), in_mfe_count=in_mfe,
                       in_reserved_mfe_count=int(stack("in_reserved_mfe").sum()),
                       control_reserve=float(cfg.control_reserve),
                       refine_trims=int(sum(int(r["refine_trims"]) for r in results)),
                       Conventions="CF-1.8")
        f.attrs["content_sha256"] = content_digest(f)
        f.attrs["complete"] = np.int8(1)
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, out)
    return {"trims": int(cfg.n_trims), "in_mfe": in_mfe, "slabs": len(results),
            "refine_trims": int(sum(int(r["refine_trims"]) for r in results)),
            "size_mb": out.stat().st_size / 1e6}


def check(path: Path) -> list[str]:
    """Every reason ``path`` is not a complete, consistent database (empty list: it is)."""
    path = Path(path)
    if not path.is_file():
        return [f"{path} does not exist"]
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        return [f"{path} is not a readable HDF5 file: {exc}"]
    problems = []
    with f:
        if f.attrs.get("format") != FORMAT:
            problems.append(f"format is {f.attrs.get('format')!r}, expected {FORMAT!r}")
        if int(f.attrs.get("complete", 0)) != 1:
            problems.append("the file is not marked complete")
        missing = [n for n in REQUIRED if n not in f]
        if missing:
            return problems + [f"missing variables {missing}"]
        shape = tuple(f[d].shape[0] for d in DIMS5)
        for name in REQUIRED:
            ds = f[name]
            if "units" not in ds.attrs:
                problems.append(f"{name} has no units attribute")
            if ds.ndim >= 5 and ds.shape[:5] != shape:
                problems.append(f"{name} has shape {ds.shape}, expected {shape}+")
        try:
            cfg = json.loads(f.attrs["config"])
            if len(cfg["h_m"]) != shape[1] or len(cfg["V_mps"]) != shape[4]:
                problems.append("the stored config does not match the dimensions")
        except (KeyError, ValueError) as exc:
            problems.append(f"unreadable config attribute: {exc}")
        status = f["status"][()]
        if not np.isin(status, list(STATUS_NAMES)).all():
            problems.append("status holds codes outside 0, 1, 2")
        want = in_mfe(status, f["stable"][()] == 1, f["controllable"][()] == 1)
        if not np.array_equal(want, f["in_mfe"][()] == 1):
            problems.append("in_mfe disagrees with status, stable and controllable")
        conv = status != 1
        if np.isnan(f["alpha"][()][conv]).any():
            problems.append("converged trims with NaN states")
        reserve = float(f.attrs.get("control_reserve", np.nan))
        left = np.stack([f[n][()] for n in TRAVEL_VARS], axis=-1)
        if not np.array_equal((f["in_mfe"][()] == 1) & keeps(left, reserve), f["in_reserved_mfe"][()] == 1):
            problems.append("in_reserved_mfe disagrees with in_mfe, travel_left_* and control_reserve")
        for pre, member in (("boundary", "in_mfe"), ("reserved_boundary", "in_reserved_mfe")):
            flags = f[f"{pre}_flags"][()]
            bv = f[f"{pre}_V"][()]
            empty = (flags & boundary.EMPTY) != 0
            if np.isnan(bv[~empty]).any() or not np.isnan(bv[empty]).all():
                problems.append(f"{pre} disagrees with its empty flags")
            member_any = (f[member][()] == 1).any(axis=(3, 4))
            if not np.array_equal(member_any, ~empty):
                problems.append(f"slices with {member} points lack a {pre} (or the reverse)")
        digest = f.attrs.get("content_sha256")
        if digest != content_digest(f):
            problems.append("content digest mismatch: the file was altered or damaged")
    return problems


HOLE_RATIO = 0.6      # a slice under this fraction of both its gamma neighbours' area is a suspect hole ...
HOLE_FLOOR = 0.5      # ... where both neighbours hold more than this [m/s rad/s]


@dataclass(frozen=True)
class Boundaries:
    """Every slice boundary of a database: V, psidot (failure, h, gamma, K) [m/s, rad/s]."""

    failure_label: tuple[str, ...]
    failure_degree_deg: np.ndarray
    h: np.ndarray
    gamma: np.ndarray
    V_axis: np.ndarray
    psidot_axis: np.ndarray
    V: np.ndarray
    psidot: np.ndarray
    flags: np.ndarray
    area: np.ndarray
    sha256: str
    envelope: str = "plain"          # "plain" MFE, or "reserved" (control_reserve kept)
    control_reserve: float = 0.0
    aircraft: str = "gtm"            # models.aircraft.AIRCRAFT (a database from before the key: the GTM)

    def index(self, label: str) -> int:
        return self.failure_label.index(label)

    def suspect_holes(self, ratio: float = HOLE_RATIO, floor: float = HOLE_FLOOR) -> list[dict]:
        """Slices whose area is below ``ratio`` x both of their gamma neighbours' (each above
        ``floor`` m/s rad/s): the signature of a continuation that broke, not of the physics (an
        envelope shrinks smoothly with gamma). Found this way: the aileron database's false holes
        before trim_grid's repair became a flood fill (docs/failures.md)."""
        A = self.area
        lo, hi = A[:, :, :-2], A[:, :, 2:]
        mid = A[:, :, 1:-1]
        hole = (mid < ratio * np.minimum(lo, hi)) & (np.minimum(lo, hi) > floor)
        return [{"failure": self.failure_label[f], "h_m": float(self.h[i]),
                 "gamma_deg": float(np.rad2deg(self.gamma[g + 1])), "area": float(mid[f, i, g]),
                 "neighbours": [float(lo[f, i, g]), float(hi[f, i, g])]} for f, i, g in zip(*np.nonzero(hole))]


def grid_differences(a: Boundaries, b: Boundaries) -> list[str]:
    """What keeps the slices of ``b`` from comparing with those of ``a``, each named with both values
    where they are scalars (empty: they compare): the aircraft, the envelope, the control reserve, K and
    the (h, gamma, V, psidot) axes. Merging databases (:func:`merge_boundaries`) and measuring a table on
    a held-out database (``envelope.slices.truth_problems``) both ask it."""
    out = [f"{name} ({y!r} against {x!r})" for name, x, y in (("the aircraft", a.aircraft, b.aircraft),
                                                              ("the envelope", a.envelope, b.envelope),
                                                              ("the control reserve", a.control_reserve,
                                                               b.control_reserve),
                                                              ("K", a.V.shape[-1], b.V.shape[-1])) if x != y]
    return out + [f"the {name} axis" for name in ("h", "gamma", "V_axis", "psidot_axis")
                  if not np.array_equal(getattr(a, name), getattr(b, name))]


def merge_boundaries(parts: list[Boundaries]) -> Boundaries:
    """One set of boundaries of the failures of several databases on the same grid (a table built
    on two databases, each one of which builds within the time allowed: the elevator's jams and the
    jams halfway between them, docs/failures.md), the failures sorted by degree (the unimpaired
    aircraft first). Refused where the aircraft, envelope, control reserve, K or an axis differ, or a
    failure is in two of them. Its ``sha256`` joins the parts' with ``+``."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    for b in parts[1:]:
        problems = grid_differences(first, b)
        if problems:
            raise ValueError(f"databases to merge differ in {', '.join(problems)}: build them from "
                             "configs with the same grid, boundary and aircraft")
    labels = [label for b in parts for label in b.failure_label]
    twice = sorted({label for label in labels if labels.count(label) > 1})
    if twice:
        raise ValueError(f"databases to merge share the failures {twice}: give each failure once")
    degree = np.concatenate([b.failure_degree_deg for b in parts])
    order = np.argsort(np.where(np.isfinite(degree), degree, -np.inf), kind="stable")

    def cat(name):
        return np.concatenate([getattr(b, name) for b in parts])[order]

    return Boundaries(tuple(labels[i] for i in order), degree[order], first.h, first.gamma, first.V_axis,
                      first.psidot_axis, cat("V"), cat("psidot"), cat("flags"), cat("area"),
                      "+".join(b.sha256 for b in parts), first.envelope, first.control_reserve, first.aircraft)


def read_boundaries(path: Path, envelope: str = "plain") -> Boundaries:
    """The boundaries and axes of a database (checked to be complete): of the plain MFE, or of
    the ``"reserved"`` one."""
    if envelope not in BOUNDARY_PREFIXES:
        raise ValueError(f"envelope must be one of {sorted(BOUNDARY_PREFIXES)}, got {envelope!r}")
    pre = BOUNDARY_PREFIXES[envelope]
    with h5py.File(path, "r") as f:
        if int(f.attrs.get("complete", 0)) != 1:
            raise ValueError(f"{path} is not a complete MFE database; run python -m pipelines.database --check")
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path} has format {f.attrs.get('format')!r}, this program reads {FORMAT!r}; "
                             "rebuild it with make database")
        labels = tuple(x.decode() if isinstance(x, bytes) else str(x) for x in f["failure_label"][()])
        reserve = float(f.attrs["control_reserve"]) if envelope == "reserved" else 0.0
        return Boundaries(labels, f["failure_degree_deg"][()], f["h"][()], f["gamma"][()], f["V"][()],
                          f["psidot"][()], f[f"{pre}_V"][()], f[f"{pre}_psidot"][()],
                          f[f"{pre}_flags"][()], f[f"{pre}_area"][()], str(f.attrs["content_sha256"]),
                          envelope, reserve, str(f.attrs.get("aircraft", "gtm")))
