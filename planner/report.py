"""``report.html``: one self-contained page (plotly.js inlined). It leads with the verdict and its
reason, then the figures that decide it, each with its unit and rounding (:data:`SUMMARY_ROWS`),
the ranked candidate runways where there were several, an interactive 3-D view of terrain,
planned and flown paths, the time histories, and the envelope with the chosen trim points."""
from __future__ import annotations

import html
from pathlib import Path

import numpy as np


# the summary's figures as the report shows them: key, label, unit, decimals
SUMMARY_ROWS = (("failure", "failure (flown)", "", None), ("planned_failure", "failure (planned for)", "", None),
                ("mode", "planner", "", None), ("runway", "runway flown", "", None),
                ("time_to_first_command_ms", "first command", "ms", 0),
                ("time_to_first_segment_s", "first segment after the failure", "s", 2),
                ("altitude_lost_before_plan_m", "altitude lost before it", "m", 0),
                ("segments", "segments", "", 0), ("replans", "replans", "", 0),
                ("traverse_time_s", "flight time", "s", 0), ("cost", "cost (running, u'Ru)", "", 3),
                ("commanded_min_clearance_m", "least clearance, commanded", "m", 0),
                ("sim_min_clearance_m", "least clearance, flown", "m", 0),
                ("sim_max_tracking_error_m", "largest tracking error", "m", 0),
                ("sim_max_alpha_deg", "largest alpha", "deg", 1), ("sim_max_phi_deg", "largest |phi|", "deg", 1),
                ("sim_max_bank_error_deg", "largest bank error (flown - reference)", "deg", 1),
                ("sim_bank_correction_clipped_s", "bank correction at its clip", "s", 0),
                ("sim_touchdown_error_m", "touchdown from the threshold (along, across)", "m", 0),
                ("sim_touchdown_speed_mps", "airspeed at touchdown (no flare modelled)", "m/s", 1),
                ("sim_touchdown_sink_mps", "sink rate at touchdown", "m/s", 1),
                ("sim_touchdown_bank_deg", "bank at touchdown", "deg", 1),
                ("sim_min_control_reserve", "least control travel left, flown", "%", 0))


def _fmt(value, unit: str, nd) -> str:
    if value is None:
        return "-"
    if isinstance(value, dict):
        scale = 100.0 if unit == "%" else 1.0
        return ", ".join(f"{k} {_fmt(v * scale if isinstance(v, (int, float)) else v, unit, nd)}"
                         for k, v in value.items())
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    if not np.isfinite(value):
        return "-"
    return f"{value:.{nd}f}" + (f" {unit}" if unit else "")


def summary_rows(summary: dict) -> list[tuple[str, str]]:
    """(label, text) of the figures the report leads with, each with its unit and rounding."""
    return [(label, _fmt(summary[k], unit, nd)) for k, label, unit, nd in SUMMARY_ROWS if k in summary]


def write_report(path: Path, sc, summary: dict, hist, flight, envelope) -> Path:
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    from planner.figures import terrain_grid
    from planner.frame import EAST_LABEL, NORTH_LABEL

    P = np.column_stack([hist.x, hist.y, hist.h])
    F = np.column_stack([flight.x, flight.y, flight.h])
    X, Y, Z = terrain_grid(sc.terrain, [P, F], n=90)
    f3 = go.Figure([
        # plotly's scene is right-handed with z up: east on its x axis, north on its y axis
        go.Surface(x=Y / 1e3, y=X / 1e3, z=Z, colorscale="Earth", opacity=0.75, showscale=False, name="terrain"),
        go.Scatter3d(x=P[:, 1] / 1e3, y=P[:, 0] / 1e3, z=P[:, 2], mode="lines", line=dict(width=5, color="red"),
                     name="planned"),
        go.Scatter3d(x=F[::10, 1] / 1e3, y=F[::10, 0] / 1e3, z=F[::10, 2], mode="lines",
                     line=dict(width=3, color="blue"), name="flown (6-DoF)"),
        go.Scatter3d(x=[sc.runway.y / 1e3], y=[sc.runway.x / 1e3], z=[sc.runway.h], mode="markers",
                     marker=dict(size=6, color="black", symbol="square"), name="runway"),
    ])
    f3.update_layout(title="terrain and paths (north-east frame: east right, north up) [km, m]", height=650,
                     scene=dict(xaxis_title=EAST_LABEL, yaxis_title=NORTH_LABEL, zaxis_title="h [m]"))
    rows = [("h", "h [m]", 1.0), ("V", "V [m/s]", 1.0), ("alpha", "α [deg]", 180 / np.pi),
            ("phi", "φ [deg]", 180 / np.pi), ("beta", "β [deg]", 180 / np.pi), ("theta", "θ [deg]", 180 / np.pi)]
    ft = make_subplots(rows=len(rows), cols=1, shared_xaxes=True, subplot_titles=[r[1] for r in rows])
    for i, (k, label, s) in enumerate(rows, start=1):
        ft.add_trace(go.Scatter(x=hist.t, y=getattr(hist, k) * s, name=f"planned {k}", line=dict(color="red")), i, 1)
        ft.add_trace(go.Scatter(x=flight.t[::10], y=getattr(flight, k)[::10] * s, name=f"flown {k}",
                                line=dict(color="blue")), i, 1)
    ft.update_layout(height=1300, title="time histories: planned (re-trimmed) and flown", showlegend=False)
    fe = go.Figure()
    ig = int(np.argmin(np.abs(envelope.gamma - np.median(hist.gamma))))
    for ih, h in enumerate(envelope.h):
        if envelope.exists[ih, ig]:
            fe.add_trace(go.Scatter(x=np.r_[envelope.V[ih, ig], envelope.V[ih, ig, :1]],
                                    y=np.rad2deg(np.r_[envelope.psidot[ih, ig], envelope.psidot[ih, ig, :1]]),
                                    mode="lines", name=f"envelope h = {h:.0f} m"))
    fe.add_trace(go.Scatter(x=hist.V, y=np.rad2deg(hist.psidot), mode="markers", name="chosen trim points",
                            marker=dict(color=hist.h, colorscale="Viridis", size=6, showscale=True,
                                        colorbar=dict(title="h [m]"))))
    fe.update_layout(title=f"estimated impaired envelope (γ = {np.rad2deg(envelope.gamma[ig]):.0f}° slices) "
                           "and the planned manoeuvres", xaxis_title="V [m/s]", yaxis_title="ψ̇ [deg/s]", height=550)
    table = "".join(f"<tr><th>{html.escape(label)}</th><td>{html.escape(text)}</td></tr>"
                    for label, text in summary_rows(summary))
    ranked = summary.get("runways") or []
    if len(ranked) > 1:
        cols = ("rank", "name", "verdict", "distance_km", "cost", "duration_s", "min_clearance_margin_m",
                "min_envelope_margin", "planning_s", "reason")
        head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
        body = "".join("<tr>" + "".join(f"<td>{html.escape('' if r.get(c) is None else str(r.get(c)))}</td>"
                                        for c in cols) + "</tr>" for r in ranked)
        table += f"</table><h2>Candidate runways, ranked</h2><table id=\"runways\"><tr>{head}</tr>{body}"
    parts = [f3.to_html(full_html=False, include_plotlyjs=True, div_id="view3d"),
             ft.to_html(full_html=False, include_plotlyjs=False, div_id="histories"),
             fe.to_html(full_html=False, include_plotlyjs=False, div_id="envelope")]
    css = {"flown safely": "safe", "unsafe": "unsafe"}.get(summary.get("verdict_class"), "refused")
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>mfeplan: {html.escape(sc.name)}</title>
<style>body{{font-family:sans-serif;margin:1.5em}} table{{border-collapse:collapse}}
th,td{{border:1px solid #ccc;padding:3px 8px;text-align:left}}
#verdict{{font-size:1.3em;padding:.4em .8em;border-radius:4px}} .safe{{background:#d9f2d9}}
.unsafe{{background:#f8d0d0}} .refused{{background:#fdf0c8}}</style></head>
<body><h1>Emergency plan: {html.escape(sc.name)} ({html.escape(summary.get('failure', ''))})</h1>
<p id="verdict" class="{html.escape(css)}"><b>{html.escape(str(summary.get('verdict_class', 'no verdict')))}</b>:
{html.escape(str(summary.get('reason', '')))}</p>
<table id="summary">{table}</table>
{''.join(parts)}
</body></html>"""
    path.write_text(page, encoding="utf-8")
    return path
