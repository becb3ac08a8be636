"""Locate, verify and load NASA's aerodynamic database (SPEC §5; shared/gtm/README.md).

The file is NASA's, under the NASA Open Source Agreement 1.3, and is never part of this
repository: it is read from ``$GTM_AERO_DB`` or, where that is unset, from the copy that
``make setup`` fetched into ``data/``.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from models.aircraft import AircraftDataError

ENV_VAR = "GTM_AERO_DB"
FILENAME = "T2_polynomial_aerodatabase.mat"
SHA256 = "7f34845a54bcecdd788f91226b6be6b386612b3cb691a42538854b4c49466f5c"
SIZE_BYTES = 1154557
NASA_COMMIT = "9717143270144aca1f5d38d7c24c0fce678d1589"
NASA_PATH = "gtm_design/config/" + FILENAME
SOURCE = (
    f"NASA GTM Design Simulation (LAR-17625-1, NOSA 1.3), github nasa/GTM_DesignSim at commit "
    f"{NASA_COMMIT}, file {NASA_PATH}"
)
DEFAULT_PATH = Path(__file__).resolve().parents[2] / "data" / FILENAME
TABLES = ("C6_bas", "dC3_sym", "dC6_rud", "dC6_ail", "dC6_spo", "dC3_ele", "flaps",
          "dC3_lgr", "dC3_p", "dC3_q", "dC3_r", "dC6_w", "dC6_damage")


class AeroDatabaseError(AircraftDataError):
    """NASA's aerodynamic database is missing, unreadable or not the expected file."""


def _how_to_get() -> str:
    return (f"Set {ENV_VAR} to the path of {FILENAME} (sha256 {SHA256}), from {SOURCE}; "
            f"or run `make setup` with internet access, which fetches it into {DEFAULT_PATH}.")


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def locate(path: str | os.PathLike | None = None) -> Path:
    """The database path: the argument, else ``$GTM_AERO_DB``, else ``data/``; verified."""
    if path is None:
        env = os.environ.get(ENV_VAR)
        path = Path(env) if env else DEFAULT_PATH
        origin = f"${ENV_VAR}={env}" if env else f"{ENV_VAR} is unset, so the default {DEFAULT_PATH}"
    else:
        origin = f"the path given, {path}"
    path = Path(path)
    if not path.is_file():
        raise AeroDatabaseError(f"NASA aero database not found ({origin}). {_how_to_get()}")
    verify(path)
    return path


def verify(path: Path) -> None:
    """Raise :class:`AeroDatabaseError` unless ``path`` has NASA's sha256."""
    try:
        digest = sha256_of(path)
    except OSError as exc:
        raise AeroDatabaseError(f"cannot read NASA aero database {path}: {exc}. {_how_to_get()}") from exc
    if digest != SHA256:
        raise AeroDatabaseError(
            f"{path} is not NASA's {FILENAME}: sha256 {digest}, expected {SHA256} "
            f"(altered, truncated or another version). {_how_to_get()}")


def load(path: str | os.PathLike | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Every table of SPEC §5 as float64 arrays: ``{name: {field: array}}``.

    ``dC6_damage`` is nested: ``{"bas": {...}, "ddscale": {...}, "ddinc": {...}}``.
    """
    from scipy.io import loadmat

    path = locate(path)
    try:
        mat = loadmat(path, squeeze_me=True, struct_as_record=False)
    except Exception as exc:  # scipy raises several types for a broken file
        raise AeroDatabaseError(f"cannot parse {path} as a MAT-file: {exc}. {_how_to_get()}") from exc

    def to_dict(obj):
        out = {}
        for name in obj._fieldnames:
            val = getattr(obj, name)
            if hasattr(val, "_fieldnames"):
                out[name] = to_dict(val)
            elif isinstance(val, np.ndarray) and val.dtype.kind in "iuf":
                out[name] = val.astype(np.float64)
            elif isinstance(val, (int, float, np.number)):
                out[name] = np.float64(val)
            else:
                out[name] = val
        return out

    missing = [t for t in TABLES if t not in mat]
    if missing:
        raise AeroDatabaseError(f"{path} lacks tables {missing}. {_how_to_get()}")
    return {t: to_dict(mat[t]) for t in TABLES}
