"""A slow, independent consistency check of a plan against its model (used by the tests and
for debugging a planner change): every invariant that Algorithm 3 promises, recomputed from the
GP instead of trusted from the planner's bookkeeping."""

from __future__ import annotations

import numpy as np

from gpatlas._validate import positive
from gpatlas.atlas.chart import chart_radius
from gpatlas.atlas.planner import Plan
from gpatlas.geometry import unit_rows

__all__ = ["sanity_check"]


def _first(bad: np.ndarray, limit: int = 5) -> str:
    idx = np.flatnonzero(bad)
    more = f" (+{idx.size - limit} more)" if idx.size > limit else ""
    return ", ".join(str(int(i)) for i in idx[:limit]) + more


def sanity_check(model, plan: Plan, tol: float = 1e-3, normal_tol: float = 1e-6,
                 basis_tol: float = 1e-9) -> list[str]:
    """Problems found in a plan (an empty list when it is consistent with ``model``).

    Checks: tree structure; chart centres on f = 0 (|f| ≤ ``tol``); stored variances and
    normals equal the GP's at the centres; orthonormal tangent bases ⟂ the normal; the radius
    rule; every child within its parent's tangent radius (and within
    ``projection.max_distance`` of its tangent plane); the metres outputs; the status against
    the plan's ``goal``.

    Parameters
    ----------
    model : ShapeModel (fitted)
    plan : Plan
    tol : float
        Allowed |f| at chart centres (the projection stops at ``projection.tol``).
    normal_tol, basis_tol : float

    Returns
    -------
    list of str
    """
    positive(tol, "tol")
    problems: list[str] = []
    charts = plan.charts
    n = len(charts)
    if n != plan.n_charts or len(plan.parents) != n:
        problems.append(f"n_charts = {plan.n_charts}, {n} charts and {len(plan.parents)} "
                        f"parents disagree")
        return problems
    frame = model.frame_
    if plan.frame is None or not np.allclose(plan.frame.centre, frame.centre) \
            or not np.isclose(plan.frame.scale, frame.scale):
        problems.append("the plan's frame differs from the model's frame")
    if n == 0:
        if plan.status != "failed":
            problems.append(f"status {plan.status!r} with an empty atlas")
        return problems
    idx = np.array([c.index for c in charts])
    par = np.array([c.parent for c in charts])
    if np.any(idx != np.arange(n)):
        problems.append(f"chart index out of order at {_first(idx != np.arange(n))}")
    if np.any(par != plan.parents):
        problems.append(f"chart.parent differs from plan.parents at {_first(par != plan.parents)}")
    if par[0] != -1 or np.any(par < -1) or np.any(par >= np.arange(n)):
        problems.append("parents do not form trees in creation order rooted at chart 0 "
                        "(and at later roots with parent -1)")
        return problems
    if np.sum(par == -1) > plan.params.limits.max_trees:
        problems.append(f"{int(np.sum(par == -1))} trees, more than max_trees = "
                        f"{plan.params.limits.max_trees}")
    C = np.array([c.centre for c in charts])
    N = np.array([c.normal for c in charts])
    T1 = np.array([c.t1 for c in charts])
    T2 = np.array([c.t2 for c in charts])
    rho = np.array([c.radius for c in charts])
    var = np.array([c.variance for c in charts])
    f, v = model.gp_.predict(C)
    bad = np.abs(f) > tol
    if np.any(bad):
        problems.append(f"charts off the surface (|f| > {tol:g}): {_first(bad)}; "
                        f"max |f| = {np.max(np.abs(f)):.3g}")
    bad = ~np.isclose(v, var, rtol=1e-6, atol=1e-9)
    if np.any(bad):
        problems.append(f"stored variance differs from the GP's at charts {_first(bad)}")
    g, _gn = unit_rows(model.gp_.gradient(C))
    bad = np.linalg.norm(N - g, axis=1) > normal_tol
    if np.any(bad):
        problems.append(f"normal differs from grad f / |grad f| at charts {_first(bad)}")
    dots = np.stack([np.einsum("ij,ij->i", T1, T1) - 1, np.einsum("ij,ij->i", T2, T2) - 1,
                     np.einsum("ij,ij->i", N, N) - 1, np.einsum("ij,ij->i", T1, T2),
                     np.einsum("ij,ij->i", T1, N), np.einsum("ij,ij->i", T2, N)])
    bad = np.any(np.abs(dots) > basis_tol, axis=0)
    if np.any(bad):
        problems.append(f"tangent basis not orthonormal or not perpendicular to the normal at "
                        f"charts {_first(bad)}")
    bad = ~np.isclose(rho, chart_radius(var / model.gp_.amplitude_, plan.params.radius),
                      rtol=1e-12, atol=1e-12)
    if np.any(bad):
        problems.append(f"radius does not follow the radius rule at charts {_first(bad)}")
    child = np.flatnonzero(par >= 0)
    if child.size:
        pa = par[child]
        delta = C[child] - C[pa]
        normal_part = np.einsum("ij,ij->i", delta, N[pa])
        tangential = np.linalg.norm(delta - normal_part[:, None] * N[pa], axis=1)
        bad = tangential > rho[pa] * (1 + 1e-9) + 1e-12
        if np.any(bad):
            problems.append(f"charts outside their parent's radius: "
                            f"{', '.join(str(int(i)) for i in child[bad][:5])}")
        bad = np.abs(normal_part) > plan.params.projection.max_distance + tol
        if np.any(bad):
            problems.append(f"charts farther than projection.max_distance from their parent's "
                            f"tangent plane: {', '.join(str(int(i)) for i in child[bad][:5])}")
    path = np.asarray(plan.path_indices, dtype=np.int64)
    if path.size:
        if np.any(path < 0) or np.any(path >= n):
            problems.append("path_indices out of range")
            return problems
        if par[path[0]] != -1:
            problems.append(f"path starts at chart {path[0]}, not at the root")
        if np.any(par[path[1:]] != path[:-1]):
            problems.append("consecutive path charts are not parent and child")
        expected = frame.to_metres(C[path])
        if plan.path_points.shape != expected.shape or \
                not np.allclose(plan.path_points, expected, rtol=0, atol=1e-9 * frame.scale):
            problems.append("path_points differ from the chart centres in metres")
        if plan.path_normals.shape != N[path].shape or \
                not np.allclose(plan.path_normals, N[path], atol=1e-12):
            problems.append("path_normals differ from the chart normals")
        if plan.path_radii.shape != rho[path].shape or \
                not np.allclose(plan.path_radii, rho[path] * frame.scale):
            problems.append("path_radii differ from the chart radii in metres")
        if plan.path_variances.shape != var[path].shape or \
                not np.allclose(plan.path_variances, var[path]):
            problems.append("path_variances differ from the chart variances")
    # the goal's test, with the gradient recomputed from the GP (not the charts' own)
    unknown = plan.goal.exceeds(var, np.linalg.norm(model.gp_.gradient(C), axis=1)
                                / frame.scale, model.gp_.amplitude_)
    # Roots.focus: a solution is also at least this variance (0 when released)
    unknown &= var >= plan.stats.get("focus_floor", 0.0)
    goal = plan.goal.describe()
    if plan.status == "solution":
        if not path.size or not unknown[path[-1]]:
            problems.append(f"status 'solution' but the leaf does not exceed the {goal}")
        elif np.any(unknown[:path[-1]]):
            problems.append("an earlier chart already exceeded the target (not the first)")
    elif plan.status == "converged" and np.any(unknown):
        problems.append(f"status 'converged' but charts {_first(unknown)} exceed the {goal}")
    return problems
