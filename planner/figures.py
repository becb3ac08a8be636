"""Planner figures (PNG), after the paper's Figs. 4-21."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.frame import EAST_LABEL, NORTH_LABEL


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def terrain_grid(terrain, paths: list[np.ndarray], n: int = 160, margin: float = 4000.0):
    """North X, east Y and elevation Z grids around the paths (columns north, east), within
    the terrain's extent."""
    allp = np.vstack([p[:, :2] for p in paths])
    (x0, y0), (x1, y1) = allp.min(axis=0) - margin, allp.max(axis=0) + margin
    ex = terrain.extent
    x0, x1, y0, y1 = max(x0, ex[0]), min(x1, ex[1]), max(y0, ex[2]), min(y1, ex[3])
    X, Y = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n), indexing="ij")
    return X, Y, terrain.elevation(X, Y)


def trajectory_3d(terrain, paths: dict[str, np.ndarray], runway, out: Path) -> Path:
    """Figs. 4-6: 3-D paths over the terrain."""
    plt = _plt()
    X, Y, Z = terrain_grid(terrain, list(paths.values()))
    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(projection="3d")
    ax.plot_surface(Y / 1e3, X / 1e3, Z, cmap="terrain", alpha=0.6, linewidth=0, rstride=4, cstride=4)
    for (name, P), c in zip(paths.items(), ("C3", "C0", "C1")):
        ax.plot(P[:, 1] / 1e3, P[:, 0] / 1e3, P[:, 2], color=c, lw=2, label=name)
    ax.scatter([runway.y / 1e3], [runway.x / 1e3], [runway.h], color="k", marker="s", s=40, label="runway")
    ax.set(xlabel=EAST_LABEL, ylabel=NORTH_LABEL, zlabel="h [m]")
    ax.legend()
    path = out / "trajectory_3d.png"
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def contour_map(terrain, paths: dict[str, np.ndarray], runway, clearance, out: Path) -> Path:
    """Fig. 7: terrain contours with both paths and the approach zone."""
    plt = _plt()
    X, Y, Z = terrain_grid(terrain, list(paths.values()))
    fig, ax = plt.subplots(figsize=(8, 7))
    cs = ax.contourf(Y / 1e3, X / 1e3, Z, levels=20, cmap="terrain")      # north up, east right
    fig.colorbar(cs, ax=ax, label="elevation [m]")
    for (name, P), c in zip(paths.items(), ("C3", "C0", "C1")):
        ax.plot(P[:, 1] / 1e3, P[:, 0] / 1e3, color=c, lw=2, label=name)
    ax.add_patch(plt.Circle((runway.y / 1e3, runway.x / 1e3), clearance.approach_radius / 1e3, fill=False, ls="--",
                            color="k", label="approach zone"))
    ax.plot(runway.y / 1e3, runway.x / 1e3, "ks", label="runway")
    ax.set(xlabel=EAST_LABEL, ylabel=NORTH_LABEL, aspect="equal")
    ax.legend(loc="best", fontsize=8)
    path = out / "contour_map.png"
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def time_histories(hist, out: Path) -> Path:
    """Figs. 8-19: planned controls and the re-trimmed states, throttle and surfaces."""
    plt = _plt()
    rows = [("h", "h [m]", 1.0), ("V", "V [m/s]", 1.0), ("gamma", "γ [deg]", 180 / np.pi),
            ("psidot", "ψ̇ [deg/s]", 180 / np.pi), ("alpha", "α [deg]", 180 / np.pi), ("beta", "β [deg]", 180 / np.pi),
            ("phi", "φ [deg]", 180 / np.pi), ("theta", "θ [deg]", 180 / np.pi), ("p", "p [deg/s]", 180 / np.pi),
            ("q", "q [deg/s]", 180 / np.pi), ("r", "r [deg/s]", 180 / np.pi), ("throttle", "throttle [-]", 1.0),
            ("elevator", "δe [deg]", 180 / np.pi), ("aileron", "δa [deg]", 180 / np.pi), ("rudder", "δr [deg]", 180 / np.pi),
            ("u", "u [m/s]", 1.0)]
    fig, axes = plt.subplots(4, 4, figsize=(15, 10), sharex=True)
    for ax, (k, label, s) in zip(axes.ravel(), rows):
        ax.plot(hist.t, getattr(hist, k) * s, lw=1)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    path = out / "time_histories.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def segment_times(segments, out: Path) -> Path:
    """Fig. 20: planning time against traverse time per segment."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    k = np.arange(len(segments))
    ax.bar(k - 0.2, [1e3 * s.plan_s for s in segments], 0.4, label="planning [ms]")
    ax.bar(k + 0.2, [1e3 * s.traverse_s for s in segments], 0.4, label="traverse [ms]")
    ax.set(yscale="log", xlabel="segment", ylabel="time [ms]")
    ax.legend()
    path = out / "segment_times.png"
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def trim_points(envelope, hist, out: Path) -> Path:
    """Fig. 21: the chosen manoeuvres inside the impaired envelope (slice at gamma nearest the mean)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 5))
    ig = int(np.argmin(np.abs(envelope.gamma - np.median(hist.gamma))))
    cmap = plt.get_cmap("viridis")
    for ih, h in enumerate(envelope.h):
        if envelope.exists[ih, ig]:
            ax.plot(np.r_[envelope.V[ih, ig], envelope.V[ih, ig, :1]],
                    np.rad2deg(np.r_[envelope.psidot[ih, ig], envelope.psidot[ih, ig, :1]]),
                    color=cmap(ih / max(len(envelope.h) - 1, 1)), lw=1, label=f"{h:.0f} m")
    sc = ax.scatter(hist.V, np.rad2deg(hist.psidot), c=hist.h, s=8, cmap="viridis", edgecolor="k", linewidth=0.2)
    fig.colorbar(sc, ax=ax, label="h [m]")
    ax.set(xlabel="V [m/s]", ylabel="ψ̇ [deg/s]", title=f"planned manoeuvres in the estimated envelope, "
           f"γ = {np.rad2deg(envelope.gamma[ig]):.0f}° slices")
    ax.legend(fontsize=7, title="h")
    path = out / "trim_points.png"
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
