"""Figures of the MFE database (PNG), after the paper's Figs. 1-3.

    python -m pipelines.figures envelope --mfe-db data/mfe.h5 --out out/figures

fig1_slices.png   V-psidot slices at 10 000 ft, gamma = -5 deg: unimpaired and jams 0/10/20/25 deg
fig2_clouds.png   3-D MFE point clouds (V, gamma, psidot): unimpaired at sea level, 10 deg jam at 10 000 ft
fig3_altitudes.png  unimpaired and 10 deg jam MFEs at several altitudes, gamma = 0
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np

from envelope import store

H_10KFT = 3048.0


def _nearest(axis, value):
    return int(np.argmin(np.abs(np.asarray(axis) - value)))


def _closed(x):
    return np.r_[x, x[:1]]


def _label_index(b: store.Boundaries, label: str) -> int | None:
    return b.failure_label.index(label) if label in b.failure_label else None


def fig1(b: store.Boundaries, out: Path) -> Path:
    import matplotlib.pyplot as plt

    ih, ig = _nearest(b.h, H_10KFT), _nearest(b.gamma, np.deg2rad(-5))
    fig, ax = plt.subplots(figsize=(7, 5))
    for label, style in (("none", "k-"), ("rudder-jam:0", "C0-"), ("rudder-jam:10", "C1-"),
                         ("rudder-jam:20", "C2-"), ("rudder-jam:25", "C3-")):
        fi = _label_index(b, label)
        if fi is None or b.flags[fi, ih, ig] & 1:
            continue
        ax.plot(_closed(b.V[fi, ih, ig]), np.rad2deg(_closed(b.psidot[fi, ih, ig])), style,
                label="unimpaired" if label == "none" else label.replace("rudder-jam:", "rudder jam ") + "°")
    ax.set(xlabel="V [m/s]", ylabel="ψ̇ [deg/s]",
           title=f"MFE slices, h = {b.h[ih]:.0f} m, γ = {np.rad2deg(b.gamma[ig]):.0f}°")
    ax.grid(alpha=0.3)
    ax.legend()
    path = out / "fig1_slices.png"
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path


def fig2(db: Path, b: store.Boundaries, out: Path) -> Path:
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 5))
    with h5py.File(db, "r") as f:
        member = f["in_mfe"]
        for k, (label, h) in enumerate((("none", 0.0), ("rudder-jam:10", H_10KFT))):
            ax = fig.add_subplot(1, 2, k + 1, projection="3d")
            fi = _label_index(b, label)
            if fi is None:
                continue
            ih = _nearest(b.h, h)
            m = member[fi, ih] == 1                                  # gamma, psidot, V
            G, P, V = np.meshgrid(b.gamma, b.psidot_axis, b.V_axis, indexing="ij")
            ax.scatter(V[m], np.rad2deg(G[m]), np.rad2deg(P[m]), s=2, c=np.rad2deg(G[m]), cmap="viridis")
            ax.set(xlabel="V [m/s]", ylabel="γ [deg]", zlabel="ψ̇ [deg/s]",
                   title=f"{'unimpaired' if label == 'none' else 'rudder jam 10°'}, h = {b.h[ih]:.0f} m")
    path = out / "fig2_clouds.png"
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path


def fig3(b: store.Boundaries, out: Path) -> Path:
    import matplotlib.pyplot as plt

    ig = _nearest(b.gamma, 0.0)
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), sharey=True)
    for ax, label in zip(axes, ("none", "rudder-jam:10")):
        fi = _label_index(b, label)
        if fi is None:
            continue
        cmap = plt.get_cmap("viridis")
        for ih, h in enumerate(b.h):
            if b.flags[fi, ih, ig] & 1:
                continue
            ax.plot(_closed(b.V[fi, ih, ig]), np.rad2deg(_closed(b.psidot[fi, ih, ig])),
                    color=cmap(ih / max(len(b.h) - 1, 1)), label=f"{h:.0f} m")
        ax.set(xlabel="V [m/s]", title=("unimpaired" if label == "none" else "rudder jam 10°") + ", γ = 0°")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("ψ̇ [deg/s]")
    axes[1].legend(title="h")
    path = out / "fig3_altitudes.png"
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path


def envelope_figures(db: Path, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    out.mkdir(parents=True, exist_ok=True)
    b = store.read_boundaries(db)
    return [fig1(b, out), fig2(db, b, out), fig3(b, out)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.figures", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    env = sub.add_parser("envelope", help="Figs. 1-3 from an MFE database")
    env.add_argument("--mfe-db", "--db", dest="db", required=True, type=Path,
                     help="the MFE database (HDF5); --db is the old name")
    env.add_argument("--out", required=True, type=Path)
    args = ap.parse_args(argv)
    problems = store.check(args.db)
    if problems:
        print(f"error: {args.db}: {problems[0]}", file=sys.stderr)
        return 2
    for p in envelope_figures(args.db, args.out):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
