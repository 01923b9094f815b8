"""Static figures (matplotlib, Agg: no display needed) for papers and terminals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from gpatlas._files import atomic_file
from gpatlas.report.data import RunData, convergence_series, history_error_note, thin
from gpatlas.report.params import ReportParams

__all__ = ["write_convergence_png", "write_surface_png"]

#: Figure sizes, inches.
CONVERGENCE_SIZE = (7.0, 5.0)
SURFACE_SIZE = (6.5, 5.5)
#: Fixed places (figure fractions) of the plots, close to what constrained layout chooses
#: for these figures, without its extra pass over every artist at each save (a second
#: projection of all the surface's faces: 40 % of the surface PNG's time).
CONVERGENCE_MARGINS = {"left": 0.13, "right": 0.98, "bottom": 0.1, "top": 0.92, "hspace": 0.08}
SURFACE_AXES = (-0.02, 0.04, 0.86, 0.92)
SURFACE_COLOURBAR = (0.85, 0.2, 0.025, 0.6)


def _save(fig: Figure, path: Path, dpi: int) -> None:
    FigureCanvasAgg(fig)
    path = Path(path)
    with atomic_file(path) as fh:
        fig.savefig(fh, format=path.suffix.lstrip(".").lower(), dpi=dpi)


def write_convergence_png(run: RunData, path, params: ReportParams | None = None) -> Path:
    """Max variance (surface and atlas) with the variance target, and paper RMSE, vs touch."""
    params = params or ReportParams()
    s = convergence_series(run)
    fig = Figure(figsize=CONVERGENCE_SIZE)
    top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw=CONVERGENCE_MARGINS)
    top.plot(*s["surface_variance"], "o-", color="#1f77b4", ms=3, label="reconstructed surface")
    top.plot(*s["atlas_variance"], "s:", color="#9467bd", ms=3,
             label="planner's atlas (planning touch k+1)")
    if len(s["target"][0]):
        top.step(*s["target"], where="post", color="#d62728", ls="--", label="variance target")
    top.set_ylabel("max GP variance")
    var = np.concatenate([s["surface_variance"][1], s["atlas_variance"][1], s["target"][1]])
    if np.isfinite(var).any():
        top.set_ylim(0, 1.1 * float(np.nanmax(var)))
    top.legend(fontsize=7, loc="best")
    top.grid(alpha=0.3)
    bottom.plot(*s["rmse_mm"], "o-", color="#2ca02c", ms=3,
                label="after touch k" + history_error_note(run.result))
    if len(s["final_rmse_mm"][0]):
        bottom.plot(*s["final_rmse_mm"], "*", color="#111111", ms=10, label="final")
    bottom.set_ylabel("mean NN error (mm)")
    bottom.set_xlabel("touch k")
    rmse = np.concatenate([s["rmse_mm"][1], s["final_rmse_mm"][1]])
    if np.isfinite(rmse).any():
        bottom.set_ylim(0, 1.15 * float(np.nanmax(rmse)))
    bottom.legend(fontsize=7, loc="best")
    bottom.grid(alpha=0.3)
    r = run.result
    fig.suptitle(f"{r.get('object', '?')} · {r.get('strategy', '?')} · seed {r.get('seed', '?')}",
                 fontsize=10)
    _save(fig, path, params.png_dpi)
    return Path(path)


def write_surface_png(run: RunData, path, params: ReportParams | None = None) -> Path:
    """A 3-D snapshot: the reconstruction coloured by GP variance, and the touch contacts."""
    import matplotlib
    from matplotlib.colors import Normalize
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    params = params or ReportParams()
    surface = run.surface
    if surface is None or len(surface.faces) > params.png_max_faces:
        surface = run.frames[-1] if run.frames else surface
    fig = Figure(figsize=SURFACE_SIZE)
    ax = fig.add_axes(SURFACE_AXES, projection="3d")
    cmap = matplotlib.colormaps[params.colorscale.lower()]
    contacts = run.contacts()
    pts = [contacts, run.initial_cloud]
    if surface is not None and len(surface.faces):
        tri = surface.vertices[surface.faces]
        face_var = surface.variance[surface.faces].mean(axis=1)
        norm = Normalize(0.0, max(float(surface.variance.max()), 1e-12))
        # Shade by the light direction so that the shape reads, then tint by variance.
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        light = np.array([0.4, -0.5, 0.75]) / np.linalg.norm([0.4, -0.5, 0.75])
        shade = 0.55 + 0.45 * np.abs(normals @ light)
        colours = cmap(norm(face_var))
        colours[:, :3] *= shade[:, None]
        ax.add_collection3d(Poly3DCollection(tri, facecolors=colours, edgecolors="none"))
        sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, cax=fig.add_axes(SURFACE_COLOURBAR), label="GP variance")
        pts.append(surface.vertices)
    else:
        cloud = thin(run.initial_cloud, params.max_cloud_points)
        if len(cloud):
            ax.scatter(*cloud.T, s=1, c="#505050", label="initial cloud")
    if len(contacts):
        ax.scatter(*contacts.T, s=8, c="#d62728", depthshade=False, label="touch contacts")
        ax.legend(loc="upper left", fontsize=8)
    allp = np.vstack([p for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((1, 3))
    centre = (allp.max(axis=0) + allp.min(axis=0)) / 2
    half = max(float(np.ptp(allp, axis=0).max()) / 2, 1e-6)
    ax.set(xlim=(centre[0] - half, centre[0] + half), ylim=(centre[1] - half, centre[1] + half),
           zlim=(centre[2] - half, centre[2] + half), xlabel="x (m)", ylabel="y (m)",
           zlabel="z (m)")
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=25, azim=-60)
    ax.tick_params(labelsize=7)
    r = run.result
    ax.set_title(f"{r.get('object', '?')} after {r.get('touches', '?')} touches", fontsize=10)
    _save(fig, path, params.png_dpi)
    return Path(path)
