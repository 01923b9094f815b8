"""Tests for gpatlas.report: run and campaign reports from a real run and a synthetic campaign."""

from __future__ import annotations

import json
import os
import re
import shutil

import numpy as np
import plotly.offline
import pytest
import trimesh
from matplotlib.image import imread
from skimage.measure import marching_cubes
from typer.testing import CliRunner

from gpatlas.cli import app
from gpatlas.explore.session import SessionLog
from gpatlas.folders.run import read_plans
from gpatlas.report import ReportParams, write_campaign_report, write_report, write_run_report
from gpatlas.report.campaign import group_stats, read_rows
from gpatlas.report.data import (
    chart_discs,
    coarsen_mesh,
    convergence_series,
    disc_outlines,
    load_run,
    thin,
    tree_edges,
)
from gpatlas.report.run import (
    ACTION,
    ANIMATED,
    ATLAS,
    CONTACTS,
    DISCS,
    FREE_SPACE,
    PATH,
    RIMS,
    SURFACE,
    TREE,
    convergence_figure,
    frame_touches,
    view_figure,
)

MAX_REPORT_BYTES = 15 * 2**20
NETWORK_LOADS = ('src="http', "src='http", 'href="http', "href='http", "url(http",
                 'url("http', "url('http", 'src="//', 'href="//')


@pytest.fixture(scope="module")
def run_report(run_folder):
    return write_run_report(run_folder)


def own_markup(text: str, shared: bool = False) -> str:
    """The page without the embedded plotly.js bundle (whose source mentions attribution
    links of map tiles, never loaded by our plots); ``shared``: the page must not embed it."""
    bundle = plotly.offline.get_plotlyjs()
    if shared:
        assert bundle not in text, "plotly.js is embedded in a page that shares one copy"
        return text
    assert bundle in text, "plotly.js is not embedded verbatim"
    return text.replace(bundle, "")


def assert_offline(path, shared: bool = False) -> None:
    """No network loads; plotly.js embedded, or (``shared``) loaded from a local copy."""
    text = own_markup(path.read_text(encoding="utf-8"), shared)
    if shared:
        assert plotly.offline.get_plotlyjs() == (path.parent / re.search(
            r"<script[^>]+\bsrc\s*=\s*\"([^\"]*plotly\.min\.js)\"", text)[1]).read_text(
            encoding="utf-8"), "the shared plotly.js is not the installed plotly's bundle"
    for pattern in NETWORK_LOADS:
        assert pattern not in text, f"{path.name} loads {pattern!r}"
    # a <script src> may only name a file beside the page (a campaign's one plotly.js)
    for src in re.findall(r"<script[^>]+\bsrc\s*=\s*\"([^\"]*)\"", text):
        assert "//" not in src and ":" not in src, f"{path.name} loads {src!r}"
        assert (path.parent / src).is_file(), f"{path.name}: {src} does not exist"
    assert not re.search(r"<link[^>]+\bhref\s*=", text), "external <link href=...>"


def assert_png_not_blank(path, min_std: float = 0.03, min_colours: int = 50) -> None:
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    rgb = img[..., :3].reshape(-1, 3)
    assert float(rgb.std()) > min_std, f"{path.name} looks blank"
    assert len(np.unique(np.round(rgb * 255).astype(np.uint8), axis=0)) > min_colours


# ----------------------------------------------------------------------------- run report
def test_run_report_files(run_folder, run_report):
    assert run_report == run_folder / "report.html"
    text = run_report.read_text(encoding="utf-8")
    assert 'id="gpatlas-view"' in text and 'id="gpatlas-convergence"' in text
    assert text.count("Plotly.newPlot") == 2
    result = json.loads((run_folder / "result.json").read_text())
    assert f"{result['touches']} touches" in text and "paper_rmse_m" in text
    assert "kernel_variance" in text  # the parameter table
    for name in ("convergence.png", "surface.png"):
        assert_png_not_blank(run_folder / name)


def test_run_report_is_offline(run_report):
    assert_offline(run_report)


def test_surface_png_shows_variance_colours(run_folder, run_report):
    """The snapshot is coloured by a colour scale (saturated pixels), not grey."""
    rgb = imread(run_folder / "surface.png")[..., :3]
    saturation = rgb.max(axis=2) - rgb.min(axis=2)
    assert (saturation > 0.25).mean() > 0.02


def test_view_figure_layers(run_folder):
    run = load_run(run_folder)
    fig = view_figure(run)
    names = [t.name for t in fig.data]
    for expected in ("reconstruction (GP variance)", "touch contacts", "free-space points",
                     "initial cloud", "ground truth", "RRT tree edges"):
        assert expected in names, expected
    assert any(n.startswith("atlas charts") for n in names)
    assert any(n.startswith("chosen path") for n in names)
    gt = fig.data[names.index("ground truth")]
    assert gt.visible == "legendonly" and 0 < gt.opacity < 1
    assert fig.layout.coloraxis.colorbar.title.text == "GP variance"
    # The charts: one fan of disc_segments triangles per chart of plan.json.
    plan = json.loads((run_folder / "plan.json").read_text())
    discs = next(t for t in fig.data if t.name.startswith("atlas charts"))
    assert len(discs.i) == len(plan["charts"]) * ReportParams().disc_segments
    path = next(t for t in fig.data if t.name.startswith("chosen path"))
    np.testing.assert_allclose(np.column_stack([path.x, path.y, path.z]),
                               plan["path"]["points"], atol=6e-5)


def test_slider_frames_match_run_files(run_folder):
    """Frame k holds frames.npz's surface k and the contacts of touches 1..k (brute force)."""
    run = load_run(run_folder)
    fig = view_figure(run)
    npz = np.load(run_folder / "frames.npz")
    touches = json.loads((run_folder / "touches.json").read_text())
    n = len(touches)
    assert [f.name for f in fig.frames] == [str(k) for k in range(n + 1)]
    steps = fig.layout.sliders[0].steps
    assert [list(s.args[0]) for s in steps] == [[str(k)] for k in range(n + 1)]
    assert fig.layout.sliders[0].active == n
    for frame in fig.frames:
        k = int(frame.name)
        assert tuple(frame.traces) == (SURFACE, CONTACTS, FREE_SPACE, ACTION, *ATLAS)
        surface, contacts = frame.data[0], frame.data[1]
        np.testing.assert_allclose(np.column_stack([surface.x, surface.y, surface.z]),
                                   npz[f"vertices_{k}"], atol=6e-5)
        np.testing.assert_array_equal(np.column_stack([surface.i, surface.j, surface.k]),
                                      npz[f"faces_{k}"])
        np.testing.assert_allclose(surface.intensity, npz[f"variance_{k}"], atol=6e-5)
        want = [c for t in touches[:k] for c in t["observation"]["contacts"]]
        got = np.column_stack([contacts.x, contacts.y, contacts.z])
        assert got.shape == (len(want), 3)
        if want:
            np.testing.assert_allclose(got, want, atol=6e-5)
    # The shown state is the last frame.
    assert len(fig.data[CONTACTS].x) == sum(len(t["observation"]["contacts"]) for t in touches)


def test_colour_scale_fits_each_frame(run_folder):
    """Frame k's colour scale spans frame k's own variances (the surface never turns one
    colour as the variance falls); the figure opens on the last frame's."""
    fig = view_figure(load_run(run_folder))
    npz = np.load(run_folder / "frames.npz")
    ranges = []
    for frame in fig.frames:
        v = npz[f"variance_{frame.name}"]
        axis = frame.layout.coloraxis
        assert (axis.cmin, axis.cmax) == pytest.approx((float(v.min()), float(v.max())))
        ranges.append(axis.cmax)
    assert len(set(ranges)) == len(ranges)  # the variance changes with every touch here
    last = fig.frames[-1].layout.coloraxis
    assert (fig.layout.coloraxis.cmin, fig.layout.coloraxis.cmax) == (last.cmin, last.cmax)


def test_atlas_hidden_and_surface_see_through(run_folder):
    """The discs open hidden (legend only), the surface see-through, with buttons for its
    opacity; the slider's frames keep both choices (they set neither)."""
    fig = view_figure(load_run(run_folder))
    assert fig.data[DISCS].name.startswith("atlas charts")
    assert fig.data[DISCS].visible == "legendonly" and fig.data[RIMS].visible == "legendonly"
    assert fig.data[TREE].visible is None and fig.data[PATH].visible is None
    assert fig.data[SURFACE].opacity == pytest.approx(ReportParams().surface_opacity)
    assert fig.data[SURFACE].opacity < 1
    menu = next(m for m in fig.layout.updatemenus if m.buttons[0].method == "restyle")
    choices = {b.args[0]["opacity"]: list(b.args[1]) for b in menu.buttons}
    assert choices == {1.0: [SURFACE], 0.6: [SURFACE], 0.3: [SURFACE]}
    for frame in fig.frames:
        assert frame.data[0].opacity is None
        assert frame.data[len(ANIMATED)].visible is None
    shown = view_figure(load_run(run_folder), ReportParams(atlas_visible=True,
                                                           surface_opacity=1.0))
    assert shown.data[DISCS].visible is True and shown.data[SURFACE].opacity == 1.0


def _xyz_of(trace) -> np.ndarray:
    return np.column_stack([trace.x, trace.y, trace.z]).astype(float)


def test_atlas_follows_the_slider(run_folder):
    """Frame k draws the plan that chose touch k (the session log's), frame 0 none."""
    fig = view_figure(load_run(run_folder))
    with SessionLog.open(run_folder / "session.sqlite") as log:
        atlases = {e.touch + 1: e.plan["atlas"] for e in log.entries()}
    segments = ReportParams().disc_segments
    charts = []
    for frame in fig.frames:
        k = int(frame.name)
        discs, path = (frame.data[len(ANIMATED) + ATLAS.index(t)] for t in (DISCS, PATH))
        atlas = atlases.get(k)
        if atlas is None:
            assert len(discs.x) == 0 and len(path.x) == 0
            continue
        assert len(discs.i) == len(atlas["charts"]) * segments
        np.testing.assert_allclose(_xyz_of(path), atlas["path"]["points"], atol=6e-5)
        charts.append(len(atlas["charts"]))
    assert len(charts) == 3 and len(set(charts)) > 1  # three different plans were drawn


def test_atlas_without_log_shows_plan_json(run_folder, tmp_path):
    """Without session.sqlite every frame leaves the atlas alone: plan.json is drawn."""
    folder = tmp_path / "nolog"
    shutil.copytree(run_folder, folder, ignore=shutil.ignore_patterns("session.sqlite*",
                                                                      "report.html", "*.png"))
    fig = view_figure(load_run(folder))
    assert all(tuple(f.traces) == ANIMATED for f in fig.frames)
    plan = json.loads((folder / "plan.json").read_text())
    np.testing.assert_allclose(_xyz_of(fig.data[PATH]), plan["path"]["points"], atol=6e-5)


def test_one_touch_numbering(run_folder, run_report):
    """touches.json's touch, result.json's history, the slider and the touch table count the
    same touches 1, 2, ... (frame 0: before any touch)."""
    touches = json.loads((run_folder / "touches.json").read_text())
    history = json.loads((run_folder / "result.json").read_text())["history"]
    numbers = [t["touch"] for t in touches]
    assert numbers == [h["touch"] for h in history] == [t["index"] + 1 for t in touches]
    fig = view_figure(load_run(run_folder))
    assert [s.label for s in fig.layout.sliders[0].steps] == ["0", *map(str, numbers)]
    assert fig.frames[0].layout.title.text.startswith("before the first touch")
    text = run_report.read_text(encoding="utf-8")
    rows = re.findall(r"<tr><td[^>]*>(\d+)</td><td[^>]*>(?:poke|slide)</td>", text)
    assert [int(r) for r in rows] == numbers


def test_frame_touches_subsamples_evenly(run_folder):
    run = load_run(run_folder)
    assert frame_touches(run, ReportParams()) == [0, 1, 2, 3]
    assert frame_touches(run, ReportParams(max_frames=2)) == [0, 3]
    assert frame_touches(run, ReportParams(max_frames=3)) == [0, 2, 3]


def test_convergence_series_matches_files(run_folder):
    run = load_run(run_folder)
    s = convergence_series(run)
    result = json.loads((run_folder / "result.json").read_text())
    touches = json.loads((run_folder / "touches.json").read_text())
    npz = np.load(run_folder / "frames.npz")
    x, y = s["surface_variance"]
    np.testing.assert_array_equal(x, [0] + [h["touch"] for h in result["history"]])
    assert y[0] == pytest.approx(float(npz["variance_0"].max()))
    np.testing.assert_allclose(y[1:], [h["max_variance"] for h in result["history"]])
    # per touch the mesh-sample error (the paper's lattice metric is the final model's only)
    np.testing.assert_allclose(s["rmse_mm"][1], [h["mean_nn_m"] * 1e3
                                                 for h in result["history"]])
    np.testing.assert_allclose(s["atlas_variance"][1], [t["max_variance"] for t in touches])
    # the target in the variances' units: V_max times the amplitude of the touch's plan
    plans = read_plans(run_folder)
    amplitude = [plans[t["index"] + 1]["amplitude"] for t in touches]
    assert all(0 < a < 0.1 for a in amplitude)  # estimated (ml), far from 1
    np.testing.assert_allclose(s["target"][1][:-1],
                               [t["variance_target"] * a
                                for t, a in zip(touches, amplitude, strict=True)])
    assert s["final_rmse_mm"][1][0] == pytest.approx(result["mean_nn_m"] * 1e3)


def test_the_per_touch_error_is_labelled_an_estimate(run_folder, tmp_path):
    """The per-touch mean NN error is an estimate (result.json's history_mean_nn_stride): the
    convergence plot and the slider's titles say so; a run without the field (older runs:
    every sample) is not labelled."""
    result = json.loads((run_folder / "result.json").read_text())
    assert result["history_mean_nn_stride"] == 10
    note = "(estimate: 1 in 10 points, evenly spread)"
    run = load_run(run_folder)
    names = [t.name for t in convergence_figure(run).data]
    assert any(n.startswith("mean NN error after touch k") and n.endswith(note) for n in names)
    titles = [f.layout.title.text for f in view_figure(run).frames]
    assert note not in titles[0]  # before the first touch: no history entry
    assert all(note in t for t in titles[1:])
    folder = tmp_path / "older"
    shutil.copytree(run_folder, folder)
    del result["history_mean_nn_stride"]
    (folder / "result.json").write_text(json.dumps(result))
    older = load_run(folder)
    assert not any("estimate" in t.name for t in convergence_figure(older).data)
    assert not any("estimate" in f.layout.title.text for f in view_figure(older).frames)


def test_run_without_optional_files(run_folder, tmp_path):
    """Only result.json: still a report (no slider, no atlas), offline."""
    folder = tmp_path / "bare"
    folder.mkdir()
    shutil.copy(run_folder / "result.json", folder)
    out = write_run_report(folder, figures=False)
    assert_offline(out)
    fig = view_figure(load_run(folder))
    assert not fig.frames and not fig.layout.sliders
    assert "no plan.json" in out.read_text()


def _sphere_frame(radius_cells: float, n: int = 40, half: float = 0.06):
    """A marching-cubes sphere on an n³ grid (as dense as a resolution-40 history frame)."""
    axis = np.linspace(-half, half, n)
    gx, gy, gz = np.meshgrid(axis, axis, axis, indexing="ij")
    r = radius_cells * (axis[1] - axis[0])
    field = np.sqrt(gx**2 + gy**2 * 0.8 + gz**2) - r
    verts, faces, _, _ = marching_cubes(field, 0.0, spacing=(axis[1] - axis[0],) * 3)
    return verts - half, faces


def test_report_size_bound_for_30_touches(run_folder, tmp_path):
    """30 touches with resolution-40-sized frames stay under 15 MB (all frames embedded)."""
    folder = tmp_path / "long"
    shutil.copytree(run_folder, folder, ignore=shutil.ignore_patterns("report.html", "*.png"))
    touches = json.loads((folder / "touches.json").read_text())
    long = [dict(touches[i % len(touches)], index=i) for i in range(30)]
    (folder / "touches.json").write_text(json.dumps(long))
    rng = np.random.default_rng(3)
    frames = {}
    for k in range(31):
        verts, faces = _sphere_frame(14.0 + 0.1 * k)
        frames[f"vertices_{k}"] = verts.astype(np.float32)
        frames[f"faces_{k}"] = faces.astype(np.int32)
        frames[f"variance_{k}"] = rng.uniform(0, 0.5, len(verts)).astype(np.float32)
    assert len(frames["vertices_30"]) > 3000  # as many as a real resolution-40 frame
    np.savez_compressed(folder / "frames.npz", **frames)
    out = write_run_report(folder, figures=False)
    assert len(view_figure(load_run(folder)).frames) == 31
    size = out.stat().st_size
    assert size < MAX_REPORT_BYTES, f"{size / 2**20:.1f} MB"


# ----------------------------------------------------------------------------- geometry
def test_chart_discs_against_loop_reference():
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(5, 3))
    normals = rng.normal(size=(5, 3))
    normals[0] = [1.0, 0.0, 0.0]  # the helper-axis switch
    radii = rng.uniform(0.1, 1.0, 5)
    seg = 12
    verts, faces = chart_discs(centres, normals, radii, seg)
    assert verts.shape == (5 * (seg + 1), 3) and faces.shape == (5 * seg, 3)
    for c in range(5):
        n = normals[c] / np.linalg.norm(normals[c])
        base = c * (seg + 1)
        assert np.allclose(verts[base], centres[c])
        for s in range(seg):
            rim = verts[base + 1 + s]
            assert np.linalg.norm(rim - centres[c]) == pytest.approx(radii[c])
            assert abs(np.dot(rim - centres[c], n)) < 1e-12
            assert list(faces[c * seg + s]) == [base, base + 1 + s, base + 1 + (s + 1) % seg]
        # consecutive rim points are 2π/seg apart around the normal, always the same way
        a, b = verts[base + 1] - centres[c], verts[base + 2] - centres[c]
        assert np.dot(np.cross(a, b), n) > 0
        assert np.arccos(np.dot(a, b) / radii[c] ** 2) == pytest.approx(2 * np.pi / seg)
    outline = disc_outlines(centres, normals, radii, seg)
    assert np.isnan(outline[:, 0]).sum() == 4 and len(outline) == 5 * (seg + 2) - 1


def test_tree_edges_against_loop_reference():
    rng = np.random.default_rng(1)
    centres = rng.normal(size=(6, 3))
    parents = np.array([-1, 0, 0, 1, 3, 2])
    edges = tree_edges(centres, parents)
    want = []
    for child, parent in enumerate(parents):
        if parent >= 0:
            want.append((centres[parent], centres[child]))
    segments = edges.reshape(-1, 3)
    got = [(segments[3 * i], segments[3 * i + 1]) for i in range(len(want))]
    for (a, b), (c, d) in zip(got, want, strict=True):
        assert np.allclose(a, c) and np.allclose(b, d)
    assert np.isnan(edges).any(axis=1).sum() == len(want) - 1
    assert tree_edges(centres[:1], [-1]).shape == (0, 3)


def test_coarsen_mesh_keeps_shape():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    verts, faces = coarsen_mesh(sphere.vertices, sphere.faces, 2000)
    assert 200 < len(faces) <= 2000
    assert faces.max() < len(verts)
    assert np.all(np.abs(np.linalg.norm(verts, axis=1) - 0.05) < 0.005)
    assert np.all((faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
                  & (faces[:, 0] != faces[:, 2]))
    _, small_f = coarsen_mesh(sphere.vertices, sphere.faces, 10**6)
    assert small_f is sphere.faces or np.array_equal(small_f, sphere.faces)


def coarsen_mesh_reference(vertices, faces, max_faces):
    """Slow twin of coarsen_mesh: the same clustering with row-wise np.unique(axis=0)."""
    extent = float(np.ptp(vertices, axis=0).max())
    cell = extent / np.sqrt(max_faces)
    for _ in range(20):
        keys = np.floor(vertices / cell).astype(np.int64)
        _, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        f = inverse[faces]
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
        f = f[np.sort(first)]
        if len(f) <= max_faces:
            break
        cell *= 1.3
    counts = np.bincount(inverse)
    merged = np.stack([np.bincount(inverse, weights=vertices[:, i]) for i in range(3)], 1)
    return merged / counts[:, None], f


def test_coarsen_mesh_matches_its_slow_reference_twin():
    mesh = trimesh.creation.torus(0.05, 0.02, major_sections=80, minor_sections=40)
    mesh.vertices += [0.3, -0.2, 0.1]  # negative and positive grid keys
    for max_faces in (300, 2000):
        verts, faces = coarsen_mesh(mesh.vertices, mesh.faces, max_faces)
        ref_verts, ref_faces = coarsen_mesh_reference(mesh.vertices, mesh.faces, max_faces)
        np.testing.assert_array_equal(faces, ref_faces)
        np.testing.assert_array_equal(verts, ref_verts)


def test_row_codes_sort_as_the_rows():
    """One code per row in the rows' lexicographic order, also past 63 bits of codes."""
    from gpatlas.report.data import _row_codes

    rng = np.random.default_rng(3)
    for high in (50, 2**40):
        rows = rng.integers(0, high, size=(400, 3))
        rows[::7] = rows[3]  # repeated rows
        _, inverse = np.unique(_row_codes(rows), return_inverse=True)
        _, expected = np.unique(rows, axis=0, return_inverse=True)
        np.testing.assert_array_equal(inverse.reshape(-1), expected.reshape(-1))


def test_thin_is_deterministic_and_bounded():
    pts = np.arange(3000.0).reshape(-1, 3)
    out = thin(pts, 300)
    assert len(out) <= 300 and np.array_equal(out, pts[::4])
    assert thin(pts, 5000) is pts


# ----------------------------------------------------------------------------- campaign
def brute_stats(rows):
    out = {}
    for r in rows:
        if r["status"] != "ok":
            continue
        out.setdefault((r["object"], r["strategy"]), []).append(r)
    stats = {}
    for key, sel in out.items():
        t = [float(r["touches"]) for r in sel]
        e = [float(r["paper_rmse_m"]) * 1e3 for r in sel]
        stats[key] = (np.mean(t), np.std(t, ddof=1), np.mean(e), np.std(e, ddof=1), len(sel))
    return stats


def test_group_stats_against_brute_force(campaign_folder, campaign_expected):
    rows = read_rows(campaign_folder / "results.csv")
    got = group_stats(rows)
    want = brute_stats(campaign_expected["rows"])
    assert set(got) == set(want)
    for key, (tm, ts, em, es, n) in want.items():
        assert got[key]["n"] == n
        assert got[key]["touches"] == pytest.approx((tm, ts))
        assert got[key]["rmse_mm"] == pytest.approx((em, es))
    assert got[("bowl", "random")]["n"] == 2  # the failed run does not count


def test_campaign_report(campaign_folder, campaign_expected):
    run_id, failed_id = campaign_expected["run_id"], campaign_expected["failed_id"]
    out = write_campaign_report(campaign_folder)
    assert out == campaign_folder / "report.html"
    assert_offline(out, shared=True)
    text = out.read_text(encoding="utf-8")
    # The missing run report was written and is linked relatively; rows without a folder
    # have no link.
    run_report = campaign_folder / "runs" / run_id / "report.html"
    assert run_report.is_file()
    assert f'href="runs/{run_id}/report.html"' in text
    assert text.count('href="runs/') == 1
    # The paper-style table cells, computed independently.
    for (obj, strategy), (tm, ts, em, es, _) in brute_stats(campaign_expected["rows"]).items():
        cell = f"{tm:.1f} ± {ts:.1f}"
        assert cell in text, (obj, strategy, cell)
        assert f"{em:.2f} ± {es:.2f}" in text
    assert failed_id in text and "RuntimeError: boom" in text
    assert 'id="gpatlas-campaign"' in text
    assert "synthetic &lt;b&gt;summary&lt;/b&gt;" in text  # summary.md, escaped


def test_campaign_run_reports_share_one_plotly_js(campaign_folder, campaign_expected,
                                                 run_report):
    out = write_campaign_report(campaign_folder)
    shared = campaign_folder / "plotly.min.js"
    assert shared.is_file() and shared.stat().st_size > 3e6
    assert 'src="plotly.min.js"' in out.read_text(encoding="utf-8")
    report = campaign_folder / "runs" / campaign_expected["run_id"] / "report.html"
    text = report.read_text(encoding="utf-8")
    assert '<script charset="utf-8" src="../../plotly.min.js">' in text
    assert_offline(report, shared=True)
    # the library is not embedded: the campaign's run report is a fraction of a standalone one
    assert report.stat().st_size < 0.25 * run_report.stat().st_size
    assert run_report.stat().st_size > shared.stat().st_size  # the standalone one embeds it
    assert "Plotly.newPlot" in text
    mtime = shared.stat().st_mtime_ns
    write_campaign_report(campaign_folder)  # an identical copy is not rewritten
    assert shared.stat().st_mtime_ns == mtime


def test_campaign_run_reports_coarsen_the_ground_truth(campaign_folder, campaign_expected,
                                                      tmp_path):
    """Every run of an object repeats its mesh: campaign run reports draw it with at most
    ``campaign_ground_truth_faces`` faces (the rest of the page as a standalone report)."""
    write_campaign_report(campaign_folder)
    run = campaign_folder / "runs" / campaign_expected["run_id"]
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    params = ReportParams()
    assert len(trimesh.load(copy / "ground_truth.ply").faces) > \
        params.campaign_ground_truth_faces  # so that the bound matters
    fine = write_run_report(copy, figures=False, plotly_js="../../plotly.min.js").read_text()
    coarse = write_run_report(copy, params.with_(max_ground_truth_faces=params.
                                                 campaign_ground_truth_faces), figures=False,
                              plotly_js="../../plotly.min.js").read_text()
    assert (run / "report.html").read_text() == coarse != fine
    assert len(coarse) < len(fine)


def test_campaign_report_rewrites_stale_run_report(campaign_folder, campaign_expected):
    write_campaign_report(campaign_folder)
    run = campaign_folder / "runs" / campaign_expected["run_id"]
    report = run / "report.html"
    report.write_text("stale")
    result = run / "result.json"
    result.touch()
    stat = result.stat()
    os.utime(report, (stat.st_atime - 10, stat.st_mtime - 10))
    write_campaign_report(campaign_folder)
    assert "Plotly.newPlot" in report.read_text()


def test_campaign_report_states_the_stop_criteria_of_campaign_json(campaign_folder, tmp_path):
    shutil.copy(campaign_folder / "results.csv", tmp_path / "results.csv")
    (tmp_path / "campaign.json").write_text(json.dumps(
        {"preset": "default", "preset_params": {"stop": {"variance_target": 0.07,
                                                         "max_touches": 12}}}))
    text = write_campaign_report(tmp_path).read_text(encoding="utf-8")
    assert "variance target 0.07, touch budget 12" in text


def test_campaign_csv_missing_column(tmp_path):
    (tmp_path / "results.csv").write_text("object,strategy,seed\nmug,random,0\n")
    with pytest.raises(ValueError, match=r"results.csv: missing column\(s\) touches, "
                                         r"paper_rmse_m"):
        write_campaign_report(tmp_path)


# ----------------------------------------------------------------------------- dispatch, CLI
def test_write_report_dispatches(run_folder, campaign_folder, tmp_path):
    assert write_report(run_folder) == run_folder / "report.html"
    assert write_report(campaign_folder) == campaign_folder / "report.html"
    with pytest.raises(ValueError, match=r"neither a run folder .* nor a campaign folder"):
        write_report(tmp_path)
    with pytest.raises(FileNotFoundError, match="no such folder"):
        write_report(tmp_path / "missing")


def test_cli_report(run_folder, tmp_path):
    runner = CliRunner()
    ok = runner.invoke(app, ["report", str(run_folder)])
    assert ok.exit_code == 0, ok.output
    assert ok.output.strip().endswith("report.html")
    bad = runner.invoke(app, ["report", str(tmp_path)])
    assert bad.exit_code == 2
    assert "neither a run folder" in bad.output


def test_report_params_validate():
    with pytest.raises(ValueError, match="max_frames"):
        ReportParams(max_frames=1)
    with pytest.raises(ValueError, match="ground_truth_opacity"):
        ReportParams(ground_truth_opacity=1.5)
    with pytest.raises(ValueError, match="colorscale"):
        ReportParams(colorscale="no-such-scale")
