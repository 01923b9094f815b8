"""The report of one run: ``report.html`` (interactive, offline), ``convergence.png`` and
``surface.png``."""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from gpatlas._files import write_text_atomic
from gpatlas.folders import run as run_folder
from gpatlas.folders.run import SurfaceSnapshot
from gpatlas.geometry import spread_indices
from gpatlas.report._html import details, fmt, page, plot_div, table
from gpatlas.report.data import (
    RunData,
    chart_discs,
    coarsen_mesh,
    convergence_series,
    disc_outlines,
    history_error_note,
    load_run,
    thin,
    tree_edges,
)
from gpatlas.report.figures import write_convergence_png, write_surface_png
from gpatlas.report.params import ReportParams

__all__ = ["convergence_figure", "frame_touches", "view_figure", "write_run_report"]

VIEW_DIV = "gpatlas-view"
CONVERGENCE_DIV = "gpatlas-convergence"

#: Trace order of the 3-D view; the slider's frames replace the first four, and the atlas
#: (discs, rims, tree, chosen path) too when the session log holds the plan of every touch.
SURFACE, CONTACTS, FREE_SPACE, ACTION, DISCS, RIMS, TREE, PATH = range(8)
ANIMATED = (SURFACE, CONTACTS, FREE_SPACE, ACTION)
ATLAS = (DISCS, RIMS, TREE, PATH)
#: Surface opacities the view's buttons offer.
OPACITY_CHOICES = (1.0, 0.6, 0.3)

COLOURS = {"contacts": "#d62728", "free_space": "#17becf", "cloud": "#505050",
           "action": "#ff7f0e", "ground_truth": "#9a9a9a", "tree": "#3b3b3b",
           "path": "#e800c4", "outline": "#222222", "target": "#d62728",
           "unreachable": "#8c564b"}
#: Initial camera: horizontal distance and height (plotly's normalised scene units).
CAMERA_DISTANCE, CAMERA_HEIGHT = 1.75, 0.75
#: Length of a poke's drawn approach segment, as a fraction of the object's size.
APPROACH_FRACTION = 0.15


# ----------------------------------------------------------------------------- data → plotly
def _xyz(points: np.ndarray, decimals: int) -> dict:
    """Rounded float32 columns (plotly embeds them as compact binary arrays)."""
    p = np.round(np.asarray(points, dtype=float).reshape(-1, 3), decimals).astype(np.float32)
    return {"x": p[:, 0], "y": p[:, 1], "z": p[:, 2]}


def _line_xyz(points: np.ndarray, decimals: int) -> dict:
    """Columns with ``None`` at NaN rows (gaps between polylines)."""
    p = np.round(np.asarray(points, dtype=float).reshape(-1, 3), decimals)
    cols = [[None if math.isnan(v) else float(v) for v in p[:, i]] for i in range(3)]
    return {"x": cols[0], "y": cols[1], "z": cols[2]}


def _ijk(faces: np.ndarray, n_vertices: int) -> dict:
    dtype = np.uint16 if n_vertices < 2**16 else np.uint32
    f = np.asarray(faces).reshape(-1, 3).astype(dtype)
    return {"i": f[:, 0], "j": f[:, 1], "k": f[:, 2]}


def frame_touches(run: RunData, params: ReportParams) -> list[int]:
    """The history frames on the slider: all, or ``max_frames`` evenly spaced ones."""
    touches = [f.touch for f in run.frames]
    if len(touches) <= params.max_frames:
        return touches
    return [touches[i] for i in spread_indices(len(touches), params.max_frames)]


def _surface_trace(frame: SurfaceSnapshot | None, params: ReportParams,
                   initial: bool = False) -> go.Mesh3d:
    """The reconstruction; ``initial``: the figure's own trace, which alone sets the opacity
    (a slider frame leaves it alone, so the opacity buttons' choice persists)."""
    style = {"opacity": params.surface_opacity} if initial else {}
    if frame is None or not len(frame.faces):
        return go.Mesh3d(x=[], y=[], z=[], name="reconstruction (GP variance)",
                         showlegend=True, coloraxis="coloraxis", **style)
    return go.Mesh3d(**style, **_xyz(frame.vertices, params.coordinate_decimals),
                     **_ijk(frame.faces, len(frame.vertices)),
                     intensity=np.round(frame.variance, 4).astype(np.float32),
                     intensitymode="vertex", coloraxis="coloraxis", flatshading=False,
                     name="reconstruction (GP variance)", showlegend=True,
                     hovertemplate="variance %{intensity:.3f}<extra>surface</extra>",
                     lighting={"ambient": 0.55, "diffuse": 0.7, "specular": 0.15})


def _points_trace(points, name: str, colour: str, size: float, params: ReportParams,
                  **kwargs) -> go.Scatter3d:
    return go.Scatter3d(**_xyz(points, params.coordinate_decimals), mode="markers", name=name,
                        marker={"size": size, "color": colour}, hoverinfo="name", **kwargs)


def _action_trace(run: RunData, touch: int, params: ReportParams) -> go.Scatter3d:
    pts = run.action_points(touch, APPROACH_FRACTION * run.scale)
    kind = run.touches[touch - 1].get("action", {}).get("kind", "") if touch >= 1 else ""
    return go.Scatter3d(**_line_xyz(pts, params.coordinate_decimals), mode="lines+markers",
                        name=f"touch {touch} ({kind})" if touch >= 1 else "last touch",
                        line={"color": COLOURS["action"], "width": 6},
                        marker={"size": 3, "color": COLOURS["action"]}, hoverinfo="name")


def _colour_range(frame: SurfaceSnapshot | None) -> dict:
    """``cmin``/``cmax`` of the variance colour scale: the frame's own variance range (each
    slider step re-fits it: a fixed range turns the surface one colour as variance falls)."""
    v = np.asarray([] if frame is None else frame.variance, dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"cmin": 0.0, "cmax": 1.0}
    lo, hi = float(v.min()), float(v.max())
    return {"cmin": lo, "cmax": hi if hi > lo else lo + max(abs(lo), 1.0) * 1e-6}


def _frame_plan(run: RunData, touch: int) -> dict | None:
    """The plan drawn with frame ``touch``: the one that chose that touch (session log; none
    for the frame before any touch), or without a log ``plan.json`` on every frame."""
    return run.plans.get(touch) if run.plans else run.plan


def _atlas_traces(plan: dict | None, params: ReportParams, initial: bool = False) -> list:
    """Discs, rims, tree and chosen path of ``plan`` (DISCS..PATH; empty traces, out of the
    legend, for what it lacks). ``initial``: the figure's own traces, which alone set the
    discs' visibility (a slider frame keeps the legend's choice)."""
    plan = plan or {}
    charts = plan.get("charts") or []
    hidden = {"visible": True if params.atlas_visible else "legendonly"} if initial else {}
    empty = {"x": [], "y": [], "z": [], "showlegend": False}
    # an empty mesh names its empty index arrays: a slider frame replaces only what it names
    traces = [go.Mesh3d(name="atlas charts", legendgroup="atlas", coloraxis="coloraxis",
                        i=[], j=[], k=[], intensity=[], **empty, **hidden),
              go.Scatter3d(name="chart rims", legendgroup="atlas", mode="lines", **empty,
                           **hidden),
              go.Scatter3d(name="RRT tree edges", mode="lines", **empty),
              go.Scatter3d(name="chosen path", mode="lines+markers", **empty)]
    if charts:
        centres = np.array([c["centre"] for c in charts], dtype=float)
        normals = np.array([c["normal"] for c in charts], dtype=float)
        radii = np.array([c["radius"] for c in charts], dtype=float)
        variances = np.array([c.get("variance") or 0.0 for c in charts], dtype=float)
        parents = np.array([c.get("parent", -1) for c in charts], dtype=int)
        verts, faces = chart_discs(centres, normals, radii, params.disc_segments)
        intensity = np.repeat(variances, params.disc_segments + 1)
        traces[:3] = [go.Mesh3d(
            **_xyz(verts, params.coordinate_decimals), **_ijk(faces, len(verts)),
            intensity=intensity.astype(np.float32), intensitymode="vertex",
            coloraxis="coloraxis", opacity=params.disc_opacity, flatshading=True,
            name=f"atlas charts ({len(charts)})", showlegend=True, legendgroup="atlas",
            hovertemplate="chart variance %{intensity:.3f}<extra>atlas</extra>", **hidden),
            go.Scatter3d(
            **_line_xyz(disc_outlines(centres, normals, radii, params.disc_segments),
                        params.coordinate_decimals),
            mode="lines", name="chart rims", legendgroup="atlas", showlegend=False,
            line={"color": COLOURS["outline"], "width": 1.5}, hoverinfo="skip", **hidden),
            go.Scatter3d(
            **_line_xyz(tree_edges(centres, parents), params.coordinate_decimals),
            mode="lines", name="RRT tree edges", line={"color": COLOURS["tree"], "width": 3},
            hoverinfo="name", showlegend=True)]
    path = np.asarray((plan.get("path") or {}).get("points") or [], dtype=float).reshape(-1, 3)
    if len(path):
        traces[3] = go.Scatter3d(
            **_line_xyz(path, params.coordinate_decimals), mode="lines+markers",
            name=f"chosen path ({plan.get('status', '?')})",
            line={"color": COLOURS["path"], "width": 9},
            marker={"size": 4, "color": COLOURS["path"]}, hoverinfo="name", showlegend=True)
    return traces


def _frame_title(run: RunData, touch: int) -> str:
    hist = {h.get("touch"): h for h in run.result.get("history") or []}
    entry = hist.get(touch, {})
    frame = next((f for f in run.frames if f.touch == touch), None)
    var = entry.get("max_variance", frame.max_variance if frame is not None else None)
    error = entry.get("mean_nn_m")
    where = f"after touch {touch} of {run.n_touches}" if touch else "before the first touch"
    parts = [where, f"max variance {fmt(var)}"]
    if error is not None:
        parts.append(f"mean NN error {error * 1e3:.2f} mm{history_error_note(run.result)}")
    return " · ".join(parts)


def view_figure(run: RunData, params: ReportParams | None = None) -> go.Figure:
    """The interactive 3-D view, with a slider over the touches when frames exist."""
    params = params or ReportParams()
    touches = frame_touches(run, params)
    frames_by_touch = {f.touch: f for f in run.frames}
    last = touches[-1] if touches else run.n_touches
    shown = frames_by_touch.get(last, run.surface)
    fig = go.Figure()
    fig.add_trace(_surface_trace(shown, params, initial=True))
    fig.add_trace(_points_trace(run.contacts(last), "touch contacts", COLOURS["contacts"], 3.5,
                                params))
    fig.add_trace(_points_trace(thin(run.free_space(last), params.max_cloud_points),
                                "free-space points", COLOURS["free_space"], 2.2, params))
    fig.add_trace(_action_trace(run, last, params))
    for trace in _atlas_traces(_frame_plan(run, last), params, initial=True):
        fig.add_trace(trace)
    fig.add_trace(_points_trace(thin(run.initial_cloud, params.max_cloud_points),
                                "initial cloud", COLOURS["cloud"], 1.6, params))
    if run.ground_truth is not None:
        verts, faces = coarsen_mesh(run.ground_truth.vertices, run.ground_truth.faces,
                                    params.max_ground_truth_faces)
        fig.add_trace(go.Mesh3d(**_xyz(verts, params.coordinate_decimals),
                                **_ijk(faces, len(verts)), color=COLOURS["ground_truth"],
                                opacity=params.ground_truth_opacity, name="ground truth",
                                showlegend=True, hoverinfo="name",
                                visible=True if params.ground_truth_visible else "legendonly"))
    if len(run.unreachable):
        fig.add_trace(_points_trace(thin(run.unreachable, params.max_cloud_points),
                                    "unreachable (gripper, table)", COLOURS["unreachable"],
                                    1.6, params))

    # Fixed axis ranges over everything drawn (true aspect): the view does not jump between
    # touches.
    lo, hi = _bounds(run)
    axis = {"showbackground": True, "backgroundcolor": "#f6f6f6", "gridcolor": "#dddddd",
            "autorange": False}
    ranges = [[float(a), float(b)] for a, b in zip(lo, hi, strict=True)]
    aspect = (hi - lo) / float(np.max(hi - lo))
    fig.update_layout(
        height=params.view_height_px, margin={"l": 0, "r": 0, "t": 40, "b": 0},
        title={"text": _frame_title(run, last), "x": 0.02, "font": {"size": 14}},
        uirevision="view",
        scene={"aspectmode": "manual", "uirevision": "view",
               "aspectratio": dict(zip("xyz", map(float, aspect), strict=True)),
               "camera": {"eye": _camera_eye(run, lo, hi)},
               "xaxis": {**axis, "range": ranges[0], "title": {"text": "x (m)"}},
               "yaxis": {**axis, "range": ranges[1], "title": {"text": "y (m)"}},
               "zaxis": {**axis, "range": ranges[2], "title": {"text": "z (m)"}}},
        coloraxis={"colorscale": params.colorscale, **_colour_range(shown),
                   "colorbar": {"title": {"text": "GP variance"}, "len": 0.6, "x": 1.0}},
        legend={"x": 0.0, "y": 1.0, "bgcolor": "rgba(255,255,255,0.75)",
                "itemsizing": "constant"},
    )
    menus = [{"type": "buttons", "direction": "left", "showactive": True, "x": 1.0, "y": 1.0,
              "xanchor": "right", "yanchor": "top",
              "active": _nearest(OPACITY_CHOICES, params.surface_opacity),
              "buttons": [{"label": f"surface {o:.0%}", "method": "restyle",
                           "args": [{"opacity": o}, [SURFACE]]} for o in OPACITY_CHOICES]}]
    fig.update_layout(updatemenus=menus)
    if len(touches) > 1:
        _add_slider(fig, run, touches, frames_by_touch, params)
    return fig


def _nearest(choices, value: float) -> int:
    return int(np.argmin([abs(c - value) for c in choices]))


def _bounds(run: RunData) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corner of a box around everything the view draws, (3,) each."""
    parts = [f.vertices for f in run.frames] + [run.initial_cloud, run.contacts(),
                                                run.free_space()]
    if run.surface is not None:
        parts.append(run.surface.vertices)
    if run.ground_truth is not None:
        parts.append(np.asarray(run.ground_truth.vertices))
    for plan in [run.plan, *run.plans.values()]:
        parts.append(np.asarray([c["centre"] for c in (plan or {}).get("charts") or []],
                                dtype=float).reshape(-1, 3))
    parts += [run.action_points(k, APPROACH_FRACTION * run.scale)
              for k in range(1, run.n_touches + 1)]
    pts = np.vstack([p for p in parts if len(p)] or [np.zeros((1, 3))])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.03 * max(float(np.max(hi - lo)), 1e-3)
    return lo - pad, hi + pad


def _camera_eye(run: RunData, lo: np.ndarray, hi: np.ndarray) -> dict:
    """Look from the side where the touches were (horizontally), slightly from above."""
    contacts = run.contacts()
    direction = np.array([1.0, -1.0, 0.0])
    if len(contacts):
        d = contacts.mean(axis=0) - (lo + hi) / 2
        d[2] = 0.0
        if np.linalg.norm(d) > 1e-3 * float(np.max(hi - lo)):
            direction = d
    d = direction / np.linalg.norm(direction) * CAMERA_DISTANCE
    return {"x": float(d[0]), "y": float(d[1]), "z": CAMERA_HEIGHT}


def _add_slider(fig, run, touches, frames_by_touch, params) -> None:
    frames = []
    for k in touches:
        atlas = _atlas_traces(_frame_plan(run, k), params) if run.plans else []
        traces = [_surface_trace(frames_by_touch[k], params),
                  _points_trace(run.contacts(k), "touch contacts", COLOURS["contacts"], 3.5,
                                params),
                  _points_trace(thin(run.free_space(k), params.max_cloud_points),
                                "free-space points", COLOURS["free_space"], 2.2, params),
                  _action_trace(run, k, params), *atlas]
        # Plain dicts of the traces (validated once, as they were built): a go.Frame would
        # copy and validate them again, and fig.frames once more.
        frames.append({"name": str(k),
                       "traces": list(ANIMATED + ATLAS) if run.plans else list(ANIMATED),
                       "layout": {"title": {"text": _frame_title(run, k)},
                                  "coloraxis": _colour_range(frames_by_touch[k])},
                       "data": [t.to_plotly_json() for t in traces]})
    fig.frames = frames
    still = {"mode": "immediate", "frame": {"duration": 0, "redraw": True},
             "transition": {"duration": 0}}
    steps = [{"method": "animate", "label": str(k), "args": [[str(k)], still]} for k in touches]
    fig.update_layout(
        sliders=[{"active": len(touches) - 1, "steps": steps, "x": 0.08, "len": 0.9, "y": 0.0,
                  "pad": {"t": 10, "b": 10}, "currentvalue": {"prefix": "after touch "}}],
        updatemenus=[*fig.layout.updatemenus, {"type": "buttons", "showactive": False,
                                                "x": 0.0, "y": 0.0,
                      "xanchor": "left", "yanchor": "top", "pad": {"t": 10},
                      "buttons": [
                          {"label": "▶", "method": "animate",
                           "args": [None, {"frame": {"duration": 700, "redraw": True},
                                           "transition": {"duration": 0},
                                           "fromcurrent": True, "mode": "immediate"}]},
                          {"label": "❚❚", "method": "animate",
                           "args": [[None], {"frame": {"duration": 0, "redraw": True},
                                             "mode": "immediate"}]}]}])


# ----------------------------------------------------------------------------- convergence
def convergence_figure(run: RunData, params: ReportParams | None = None) -> go.Figure:
    """Max variance and the error (mean NN distance) against the touch count, with the
    variance target."""
    params = params or ReportParams()
    s = convergence_series(run)
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.08,
                        subplot_titles=("max GP variance", "error: mean NN distance (mm)"))

    def line(key, name, row, **kw):
        x, y = s[key]
        fig.add_trace(go.Scatter(x=x, y=y, name=name, **kw), row=row, col=1)

    line("surface_variance", "on the reconstructed surface", 1, mode="lines+markers",
         line={"color": "#1f77b4"})
    line("atlas_variance", "on the planner's atlas (planning touch k+1)", 1,
         mode="lines+markers", line={"color": "#9467bd", "dash": "dot"})
    line("target", "variance target (relative to the GP's amplitude)", 1, mode="lines",
         line={"color": "#d62728", "dash": "dash", "shape": "hv"})
    line("rmse_mm", "mean NN error after touch k" + history_error_note(run.result), 2,
         mode="lines+markers", line={"color": "#2ca02c"})
    line("final_rmse_mm", "final (result.json)", 2, mode="markers",
         marker={"symbol": "star", "size": 12, "color": "#111"})
    fig.update_xaxes(title_text="touch k", row=2, col=1, dtick=_dtick(run))
    fig.update_yaxes(rangemode="tozero")
    fig.update_layout(height=params.convergence_height_px,
                      margin={"l": 60, "r": 20, "t": 40, "b": 40},
                      legend={"orientation": "h", "y": -0.15})
    return fig


def _dtick(run: RunData):
    n = run.n_touches
    return 1 if n <= 12 else None


# ----------------------------------------------------------------------------- tables
def _flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    out = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += _flatten(v, key + ".")
        else:
            out.append((key, v))
    return out


def _value(key: str, value) -> str:
    if key.endswith("_m") and isinstance(value, float) and math.isfinite(value):
        return f"{value:.4g} m ({value * 1e3:.3g} mm)"
    if key.endswith("_m2") and isinstance(value, float) and math.isfinite(value):
        return f"{value:.4g} m² ({value * 1e6:.3g} mm²)"
    if key.endswith("_s") and isinstance(value, float) and math.isfinite(value):
        return f"{value:.3g} s"
    return fmt(value)


def _result_table(run: RunData) -> str:
    rows = [[k, _value(k, v)] for k, v in run.result.items() if k not in ("params", "history")]
    return table(["result", "value"], rows)


def _params_tables(run: RunData) -> str:
    params = run.result.get("params") or {}
    groups = []
    for name, value in params.items():
        rows = _flatten(value) if isinstance(value, dict) else [(name, value)]
        groups.append(table([name, "value"], [[k, fmt(v)] for k, v in rows]))
    return f'<div class="cols">{"".join(groups)}</div>' if groups else "<p>none recorded</p>"


def _touches_table(run: RunData) -> str:
    rows = []
    for i, r in enumerate(run.touches):
        obs = r.get("observation") or {}
        rows.append([r.get("touch", r.get("index", i) + 1),
                     (r.get("action") or {}).get("kind", "?"),
                     obs.get("status"), len(obs.get("contacts") or []),
                     len(obs.get("free_space") or []), r.get("plan_status"),
                     r.get("variance_target"), r.get("max_variance"), r.get("time_plan_s"),
                     obs.get("message", "")])
    return table(["touch", "action", "status", "contacts", "free-space", "plan",
                  "variance target", "atlas max variance", "plan time (s)", "message"], rows)


# ----------------------------------------------------------------------------- the page
def _run_title(result: dict) -> str:
    return (f"{result.get('object', '?')} · {result.get('strategy', '?')} · "
            f"{result.get('preset', '?')} · seed {result.get('seed', '?')}")


def _run_subtitle(result: dict) -> str:
    rmse = result.get("paper_rmse_m")
    rmse_text = f"{rmse * 1e3:.2f} mm" if isinstance(rmse, float) else "–"
    return (f"{result.get('touches', '?')} touches, {result.get('contacts', '?')} contacts, "
            f"{'converged' if result.get('converged') else 'not converged'} "
            f"(stop: {result.get('stop_reason', '?')}), max variance "
            f"{fmt(result.get('max_variance'))}, paper RMSE {rmse_text}")


def write_run_report(folder, params: ReportParams | None = None, figures: bool = True,
                     plotly_js: str | None = None) -> Path:
    """Write ``report.html`` (and ``convergence.png``, ``surface.png``) into a run folder.

    Parameters
    ----------
    folder : path-like
        A run folder written by :func:`gpatlas.eval.run.run_simulated` (``result.json``
        required; the other files are drawn when present).
    params : ReportParams, optional
    figures : bool
        Also write the static PNG figures.
    plotly_js : str, optional
        Path of a plotly.js copy relative to the run folder (a campaign's one copy, see
        :func:`gpatlas.report.write_campaign_report`): the page loads it instead of embedding
        the 4.8 MB library. None: the page is self-contained.

    Returns
    -------
    Path of ``report.html``.
    """
    params = params or ReportParams()
    run = load_run(folder)
    folder = run.folder
    body = ["<h2>Model and exploration</h2>"]
    notes = []
    if not run.frames:
        notes.append("no frames.npz (no per-touch history): showing the final surface only")
    if run.plan is None:
        notes.append("no plan.json: this strategy does not build an atlas")
    elif not run.plan.get("charts"):
        notes.append(f"the last plan has no charts (status {run.plan.get('status', '?')})")
    if notes:
        body.append(f"<p class=\"note\">{html.escape('; '.join(notes))}.</p>")
    body.append('<p class="note">Drag to rotate, scroll to zoom; click legend entries to show '
                "or hide layers (the ground truth and the atlas discs are hidden at first); the "
                "surface buttons set its opacity; the slider steps through the model after each "
                "touch (touch 1, 2, ... as in the touch table; 0: before any touch)"
                + (" with the plan that chose that touch" if run.plans else
                   " (no session log: the atlas drawn is plan.json's on every step)")
                + ".</p>")
    body.append(plot_div(view_figure(run, params), VIEW_DIV, first=True, plotly_js=plotly_js))
    body.append("<h2>Convergence</h2>")
    body.append(plot_div(convergence_figure(run, params), CONVERGENCE_DIV, first=False))
    body.append("<h2>Result</h2>")
    body.append(_result_table(run))
    if run.touches:
        body.append(details(f"Touches ({run.n_touches})", _touches_table(run)))
    if run.plan:
        body.append(details("Last plan", f"<pre>{html.escape(run.plan.get('message', ''))}"
                                         f"</pre>"))
    body.append(details("Parameters", _params_tables(run)))
    out = folder / run_folder.REPORT
    write_text_atomic(out, page(_run_title(run.result), _run_subtitle(run.result), body))
    if figures:
        write_convergence_png(run, folder / run_folder.CONVERGENCE_PNG, params)
        write_surface_png(run, folder / run_folder.SURFACE_PNG, params)
    return out
