"""Fetch NASA's aero database into ``data/`` and verify it (``make setup``).

    python -m models.gtm.fetch --url URL --out data/T2_polynomial_aerodatabase.mat
    python -m models.gtm.fetch --check PATH

The download goes to a temporary file beside the target and is renamed only after its
sha256 matches NASA's (shared/gtm/README.md), so a corrupt or partial copy is never left
where the model would find it.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import urllib.request
from pathlib import Path

from models.gtm import aerodb


def fetch(url: str, out: Path, timeout_s: float = 60.0) -> Path:
    """Download ``url`` to ``out`` atomically, rejecting anything but NASA's file."""
    out = Path(out)
    if out.is_file() and aerodb.sha256_of(out) == aerodb.SHA256:
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=".fetch-", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f, urllib.request.urlopen(url, timeout=timeout_s) as resp:
            while chunk := resp.read(1 << 20):
                f.write(chunk)
        aerodb.verify(Path(tmp))
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--url", help="where to download NASA's file from")
    group.add_argument("--check", type=Path, help="only verify an existing file")
    parser.add_argument("--out", type=Path, default=aerodb.DEFAULT_PATH)
    args = parser.parse_args(argv)
    try:
        if args.check is not None:
            path = aerodb.locate(args.check)
        else:
            path = fetch(args.url, args.out)
    except (aerodb.AeroDatabaseError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        if args.url:
            print(f"error: could not fetch {args.url}. {aerodb._how_to_get()}", file=sys.stderr)
        return 1
    print(f"NASA aero database OK: {path} (sha256 {aerodb.SHA256})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
