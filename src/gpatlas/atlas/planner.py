"""GPAtlasRRT: the next-best-touch planner (paper Algorithm 3, ALGORITHM.md §3–4).

An atlas of charts is grown over the GP's predicted surface f = 0 as an RRT-like tree: the
root chart sits on a training surface point (or a given start), each iteration picks a chart to
expand (the newest expandable one, or with probability ``sampling.expansion_bias`` a uniformly
random older one), samples its tangent annulus, keeps the highest-variance sample that lies
outside every other chart's ball, projects it onto f = 0 along the chart normal and makes it a
child chart. The first chart whose variance exceeds the variance target is the solution: the
path of charts from the root to it is the next tactile action (a slide along the path, or a
poke at its leaf). When every chart is exhausted first, the original stops ("converged"); with
``limits.max_trees`` > 1 a new tree is rooted where the predicted surface is uncovered and
above the target, so that "converged" holds for the whole predicted surface.

As in OMPL, the goal belongs to the problem, not to the planner: the variance target is an
argument of :meth:`AtlasRRT.solve`, not a field of :class:`AtlasParams`.

The planner works in the shape model's normalised frame (the radius rule is in normalised
units) and reports the path in metres.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from gpatlas._validate import as_points
from gpatlas.atlas.chart import (
    Chart,
    chart_from_values,
    project_to_surface,
)
from gpatlas.atlas.goal import Goal, as_goal
from gpatlas.atlas.params import AtlasParams
from gpatlas.geometry import spread_indices, unit_rows
from gpatlas.gp.surface import SurfaceParams, mean_level_set

__all__ = ["STATUSES", "AtlasParams", "AtlasRRT", "Plan", "plan_next_touch"]

STATUSES = ("solution", "converged", "budget", "failed")


# --------------------------------------------------------------------------- plan
@dataclass(frozen=True, eq=False)
class Plan:
    """The planner's answer.

    Parameters
    ----------
    status : str
        ``"solution"`` (a chart above the variance target was found; the path leads to it),
        ``"converged"`` (nothing left to expand and no chart above the target; empty path),
        ``"budget"`` (a limit of ``params.limits`` reached without a solution; the path
        leads to the highest-variance chart found, as a best-effort suggestion) or
        ``"failed"`` (no root chart could be made; empty path).
    message : str
        Human-readable summary with counts of rejected samples and degenerate normals.
    charts : tuple of Chart
        The whole atlas, normalised frame, in creation order.
    parents : (n,) int
        Parent index of every chart (-1 for a root: chart 0, and the roots of later trees
        when ``params.limits.max_trees`` > 1).
    path_indices : (k,) int
        Chart indices from the root to the leaf.
    path_points : (k, 3) float
        Chart centres along the path, metres (root first).
    path_normals : (k, 3) float
        Outward unit normals along the path.
    path_radii : (k,) float
        Chart radii along the path, metres.
    path_variances : (k,) float
        GP variance at the path's chart centres.
    n_charts : int
    time_s : float
        Wall time of ``solve``.
    time_variance_s : float
        Part of ``time_s`` spent in GP variance evaluation.
    goal : Goal
        The goal this plan was solved for (a variance target or a tolerance).
    amplitude : float
        The GP's amplitude at planning time: the variances are in its units (a variance
        target compares variance / amplitude with V_max).
    frame : Frame
        The model's frame at planning time (normalised ↔ metres).
    params : AtlasParams
    stats : dict
        Counters (iterations, samples rejected by collision, failed projections...).
    """

    status: str
    message: str
    charts: tuple
    parents: np.ndarray
    path_indices: np.ndarray
    path_points: np.ndarray
    path_normals: np.ndarray
    path_radii: np.ndarray
    path_variances: np.ndarray
    n_charts: int
    time_s: float
    time_variance_s: float
    goal: Goal
    amplitude: float = 1.0
    frame: object = None
    params: AtlasParams = field(default_factory=AtlasParams)
    stats: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"Plan.status must be one of {STATUSES}, got {self.status!r}")

    @property
    def leaf(self) -> Chart | None:
        """The last chart of the path (the solution chart for ``"solution"``), or None."""
        return self.charts[int(self.path_indices[-1])] if len(self.path_indices) else None

    @property
    def is_solution(self) -> bool:
        return self.status == "solution"

    def to_dict(self) -> dict:
        """JSON-able summary in metres: status, message, path, n_charts, time_s, amplitude,
        charts."""
        scale = self.frame.scale
        charts = [{"centre": self.frame.to_metres(c.centre).tolist(), "normal": c.normal.tolist(),
                   "radius": c.radius * scale, "variance": c.variance, "parent": c.parent}
                  for c in self.charts]
        return {
            "status": self.status,
            "message": self.message,
            "path": {"points": self.path_points.tolist(), "normals": self.path_normals.tolist(),
                     "variances": self.path_variances.tolist(),
                     "radii": self.path_radii.tolist()},
            "n_charts": int(self.n_charts),
            "time_s": float(self.time_s),
            "amplitude": float(self.amplitude),
            "charts": charts,
        }


# --------------------------------------------------------------------------- planner
def _choose_chart(expandable: np.ndarray, rng: np.random.Generator, bias: float) -> int:
    """The newest expandable chart, or with probability ``bias`` a uniformly random older
    expandable one. ``expandable`` is the ascending array of expandable indices (non-empty);
    with a single entry it is returned (no retry loop)."""
    u = rng.random()
    if expandable.size > 1 and u < bias:
        return int(expandable[rng.integers(expandable.size - 1)])
    return int(expandable[-1])


class _Atlas:
    """Growable chart arrays (normalised frame) kept by the planner during one solve."""

    def __init__(self, capacity: int):
        self.centres = np.zeros((capacity, 3))
        self.centres_sq = np.zeros(capacity)
        self.normals = np.zeros((capacity, 3))
        self.radii = np.zeros(capacity)
        self.radii_sq = np.zeros(capacity)
        self.expandable = np.zeros(capacity, dtype=bool)
        self.failures = np.zeros(capacity, dtype=np.int32)
        self.charts: list[Chart] = []
        self.time_variance = 0.0  # seconds spent in GP variance evaluation

    @property
    def n(self) -> int:
        return len(self.charts)

    def add(self, chart: Chart) -> None:
        i = self.n
        self.centres[i] = chart.centre
        self.centres_sq[i] = chart.centre @ chart.centre
        self.normals[i] = chart.normal
        self.radii[i] = chart.radius
        self.radii_sq[i] = chart.radius**2
        self.expandable[i] = True
        self.charts.append(chart)

    def inside_others(self, points: np.ndarray, exclude: int | None) -> np.ndarray:
        """(k,) bool: point lies strictly inside the ball of a chart other than ``exclude``
        (of any chart if None)."""
        n = self.n
        # ‖p − c‖² by the GEMM expansion (one small matrix product instead of a (k, n, 3)
        # difference array); the rounding error (~1e-16 at normalised scale) is irrelevant.
        d2 = (np.einsum("ij,ij->i", points, points)[:, None] + self.centres_sq[None, :n]
              - 2.0 * (points @ self.centres[:n].T))
        inside = d2 < self.radii_sq[None, :n]
        if exclude is not None:
            inside[:, exclude] = False
        return inside.any(axis=1)


class AtlasRRT:
    """GPAtlasRRT planner (OMPL-style: a named, validated parameter set; ``setup`` then
    ``solve(model, rng, variance_target)``, whose :class:`Plan` carries a status).

    Parameters
    ----------
    params : AtlasParams, optional
        None: ``AtlasParams()`` (the default preset's).

    Attributes
    ----------
    surface_u_ : (s, 3) float
        The model's training surface points in the normalised frame (root candidates).
    """

    #: Widest batch (samples + their projections) that :meth:`_expand` solves in one pass.
    _FUSED_COLUMNS = 32

    def __init__(self, params: AtlasParams | None = None):
        self.params = params

    @property
    def params_(self) -> AtlasParams:
        return self.params if self.params is not None else AtlasParams()

    def setup(self, model) -> AtlasRRT:
        """Validate the parameters and the model and cache what every solve needs.

        Parameters
        ----------
        model : ShapeModel (fitted)
        """
        if not isinstance(self.params_, AtlasParams):
            raise TypeError(f"params must be an AtlasParams, got {type(self.params).__name__}")
        if not hasattr(model, "gp_") or not hasattr(model, "frame_"):
            raise RuntimeError("the shape model is not fitted yet: call fit() with a cloud first")
        self.surface_u_ = model.frame_.to_normalised(model.surface_points_)
        if self.surface_u_.shape[0] == 0:
            raise ValueError("the shape model has no surface training points to root the atlas")
        self._key = (id(model), id(model.gp_), model.gp_.n_, id(model.frame_))
        return self

    def _ensure_setup(self, model) -> None:
        key = (id(model), id(getattr(model, "gp_", None)),
               getattr(getattr(model, "gp_", None), "n_", None), id(getattr(model, "frame_", None)))
        if getattr(self, "_key", None) != key:
            self.setup(model)

    # ------------------------------------------------------------------ solve
    def solve(self, model, rng: np.random.Generator, goal, start=None) -> Plan:
        """Grow the atlas until a chart is not yet known by ``goal`` (or a stop rule fires).

        Parameters
        ----------
        model : ShapeModel (fitted)
        rng : numpy.random.Generator
        goal : Goal or float
            The goal of this problem (:class:`~gpatlas.atlas.goal.Goal`; a number is a
            variance target V_max, checked by :data:`~gpatlas.atlas.params.VARIANCE_TARGET`):
            the first chart whose centre variance exceeds the goal's threshold there is the
            solution (V_max, or (τ ‖∇f‖ / z)² for a tolerance τ).
        start : (3,) float, metres, optional
            Root point (projected onto f = 0 along ∇f); default: a random training surface
            point (``params.roots.rule``).

        Returns
        -------
        Plan
            With ``goal`` recorded.
        """
        goal = as_goal(goal)
        self._amplitude = float(model.gp_.amplitude_)
        self._coverage = None  # the coverage surface: extracted at most once per solve
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        t0 = time.perf_counter()
        self._ensure_setup(model)
        p = self.params_
        gp, frame = model.gp_, model.frame_
        stats = {"iterations": 0, "expansions_without_free_sample": 0,
                 "samples_rejected_by_charts": 0, "projection_failures": 0,
                 "projected_inside_other_chart": 0, "degenerate_normals": 0,
                 "charts_exhausted_by_failures": 0}
        limits = p.limits
        atlas = _Atlas(limits.max_charts)

        def done(status: str, message: str, leaf: int | None) -> Plan:
            return self._plan(status, message, atlas, leaf, frame, goal, t0, stats)

        floor = self._focus_floor(model)  # Roots.focus: 0 once the least-sure region is known

        def unknown(chart: Chart) -> bool:
            return chart.variance >= floor and bool(goal.exceeds(
                chart.variance, chart.gradient_norm / frame.scale, gp.amplitude_))

        if start is not None:
            pool = frame.to_normalised(as_points(start, "start", allow_empty=False))
            if pool.shape[0] != 1:
                raise ValueError(f"start must be a single point, got {pool.shape[0]}")
        else:
            pool = self.surface_u_
        root, why = self._root(gp, atlas, pool, rng, stats)
        if root is None:
            return done("failed", f"no root chart: {why}", None)
        atlas.add(root)
        if unknown(root):
            if floor > 0:
                stats["focus_floor"] = floor
            return done("solution", f"the root chart already exceeds the {goal.describe()}", 0)

        status, solution, trees = None, None, 1
        while status is None:
            if atlas.n >= limits.max_charts:
                status = "budget"
                break
            if stats["iterations"] >= limits.max_iterations:
                status = "budget"
                stats["iteration_limit"] = True
                break
            expandable = np.flatnonzero(atlas.expandable[: atlas.n])
            if expandable.size == 0:
                uncovered = self._uncovered_above_target(model, atlas, goal, floor) \
                    if limits.max_trees > 1 else np.zeros((0, 3))
                if uncovered.shape[0] == 0 and floor > 0:
                    floor = 0.0  # the least-sure region is known: any chart not known will do
                    stats["focus_released"] = True
                    found = [c.index for c in atlas.charts if unknown(c)]
                    if found:  # the original's rule: the first one
                        status, solution = "solution", found[0]
                    continue
                if uncovered.shape[0] == 0:
                    status = "converged"
                elif trees >= limits.max_trees:
                    status = "budget"
                    stats["tree_limit"] = uncovered.shape[0]
                else:
                    trees += 1
                    stats["trees"] = trees
                    root, _why = self._root(gp, atlas, uncovered, rng, stats)
                    if root is not None:
                        atlas.add(root)
                        if unknown(root):
                            status, solution = "solution", root.index
                continue
            stats["iterations"] += 1
            j = _choose_chart(expandable, rng, p.sampling.expansion_bias)
            child = self._expand(gp, atlas, j, rng, stats)
            if child is None:
                continue
            atlas.add(child)
            if unknown(child):
                status, solution = "solution", child.index

        if floor > 0:
            stats["focus_floor"] = floor
        if status == "solution":
            return done(status, f"chart {solution} exceeds the {goal.describe()}", solution)
        if status == "converged":
            msg = f"no expandable chart left and none above the {goal.describe()}"
            if limits.max_trees > 1:
                msg += ", nor any uncovered point of the predicted surface"
            return done(status, msg, None)
        best = int(np.argmax([c.variance for c in atlas.charts]))
        if "tree_limit" in stats:
            limit = (f"max_trees = {limits.max_trees} reached with {stats['tree_limit']} "
                     f"uncovered points of the predicted surface above the target")
        elif stats.get("iteration_limit"):
            limit = f"max_iterations = {limits.max_iterations}"
        else:
            limit = f"max_charts = {limits.max_charts}"
        msg = (f"{limit} reached without a chart above the {goal.describe()}; the path leads "
               f"to the highest-variance chart {best}")
        return done(status, msg, best)

    # ---------------------------------------------------------------- pieces
    @staticmethod
    def _variance(gp, atlas: _Atlas, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = time.perf_counter()
        f, v = gp.predict(U)
        atlas.time_variance += time.perf_counter() - t
        return f, v

    def _root(self, gp, atlas: _Atlas, pool, rng, stats) -> tuple[Chart | None, str]:
        """A new root chart (index ``atlas.n``, no parent) from up to ``roots.attempts``
        random points of ``pool`` (normalised), projected onto f = 0 along ∇f."""
        p = self.params_
        if pool.shape[0] == 1:
            cand = pool
        else:
            pick = rng.choice(pool.shape[0], size=min(p.roots.attempts, pool.shape[0]),
                              replace=False)
            cand = pool[pick]
        directions, norms = unit_rows(gp.gradient(cand))
        usable = norms >= p.projection.min_gradient_norm
        stats["degenerate_normals"] += int(np.sum(~usable))
        if not np.any(usable):
            return None, "degenerate normal at every root candidate"
        proj = project_to_surface(gp, cand[usable], directions[usable], p.projection)
        converged = np.flatnonzero(proj.converged)
        # every converged candidate's variance in one pass (the first one usually serves)
        var = self._variance(gp, atlas, proj.points[converged])[1] if converged.size else ()
        for i, v in zip(converged.tolist(), var, strict=True):
            chart, _status = chart_from_values(atlas.n, -1, proj.points[i], proj.values[i],
                                              proj.gradients[i], float(v), p, gp.amplitude_)
            if chart is not None:
                return chart, "ok"
            stats["degenerate_normals"] += 1
        stats["projection_failures"] += int(np.sum(~proj.converged))
        return None, "the projection of every root candidate onto f = 0 failed"

    def _coverage_vertices(self, model) -> np.ndarray:
        """(k, 3) normalised vertices of the predicted surface on the coverage grid (the
        model does not change during a solve: the focus floor and new roots share them).

        The mean is evaluated on the narrow band around f = 0 only: the full grid's mesh (the
        same faces, vertices within ~1e-7) at a third of the cost, which was most of a
        focused plan's."""
        if self._coverage is None:
            resolution = self.params_.roots.coverage_resolution
            self._coverage = mean_level_set(model, SurfaceParams(resolution=resolution),
                                            band=True)[0]
        return self._coverage

    def _focus_floor(self, model) -> float:
        """``Roots.focus`` × the largest GP variance at evenly spread vertices of the
        predicted surface (0 when the focus is off or the surface is empty)."""
        roots = self.params_.roots
        if roots.focus == 0:
            return 0.0
        vertices = self._coverage_vertices(model)
        if len(vertices) == 0:
            return 0.0
        vertices = vertices[spread_indices(len(vertices), roots.focus_vertices)]
        return roots.focus * float(np.max(model.gp_.predict(vertices)[1]))

    def _uncovered_above_target(self, model, atlas: _Atlas, goal: Goal,
                                floor: float = 0.0) -> np.ndarray:
        """(k, 3) normalised vertices of the predicted surface outside every chart's ball
        not yet known by ``goal``, with a variance of at least ``floor``: where a new tree
        must grow (``limits.max_trees``)."""
        vertices = self._coverage_vertices(model)
        vertices = vertices[~atlas.inside_others(vertices, exclude=None)]
        # the variance only where no chart covers (the costly part: O(N²) per vertex)
        _, v = self._variance(model.gp_, atlas, vertices)
        if goal.is_tolerance:
            g = np.linalg.norm(model.gp_.gradient(vertices), axis=1) / model.frame_.scale
        else:
            g = np.zeros(len(vertices))
        return vertices[(v >= floor) & goal.exceeds(v, g, model.gp_.amplitude_)]

    def _samples(self, atlas: _Atlas, j: int, rng) -> np.ndarray:
        p = self.params_.sampling
        c = atlas.charts[j]
        k = max(p.min_samples, math.ceil(p.samples_per_radius * c.radius - 1e-9))
        rho = c.radius * p.failure_radius_shrink ** int(atlas.failures[j])
        r = rho * np.sqrt(rng.uniform(p.annulus_inner_fraction**2, 1.0, k))
        theta = rng.uniform(0.0, 2.0 * np.pi, k)
        return (c.centre + (r * np.cos(theta))[:, None] * c.t1
                + (r * np.sin(theta))[:, None] * c.t2)

    def _free_samples(self, atlas: _Atlas, j: int, rng, stats) -> np.ndarray | None:
        """The expansion samples of chart ``j`` outside every other chart; None (and chart
        ``j`` no longer expandable) when there is none."""
        samples = self._samples(atlas, j, rng)
        free = ~atlas.inside_others(samples, exclude=j)
        n_free = int(np.count_nonzero(free))
        stats["samples_rejected_by_charts"] += samples.shape[0] - n_free
        if n_free == 0:
            atlas.expandable[j] = False
            stats["expansions_without_free_sample"] += 1
            return None
        return samples if n_free == samples.shape[0] else samples[free]

    def _expand(self, gp, atlas: _Atlas, j: int, rng, stats) -> Chart | None:
        """Try to grow one child of chart ``j``; update expandability on failure.

        The same chart as :meth:`_expand_reference` (up to rounding), with fewer passes over
        the GP's factor. Ranking on the tangent plane needs the variance at the samples, and
        the child's radius the variance at its centre, a projected sample: done in that order
        it costs two triangular solves per chart, one of them for a single point, and each
        solve reads the whole N×N factor (memory-bound: below ~16 right-hand sides the time
        hardly depends on their number). So every free sample is projected first (Newton on
        a few points is O(N) each) and one solve serves the samples and their projections;
        when that batch would be wide (> ``_FUSED_COLUMNS``) the two solves are kept, the
        second for the few projected candidates together.
        """
        p = self.params_
        sampling = p.sampling
        if sampling.sample_variance != "tangent":
            return self._expand_reference(gp, atlas, j, rng, stats)
        samples = self._free_samples(atlas, j, rng, stats)
        if samples is None:
            return None
        parent = atlas.charts[j]
        k, best = samples.shape[0], sampling.projection_candidates
        if 2 * k <= self._FUSED_COLUMNS:
            proj = project_to_surface(gp, samples, parent.normal, p.projection)
            _, v = self._variance(gp, atlas, np.concatenate([samples, proj.points]))
            v_centre = v[k:]
            rows = np.argsort(-v[:k], kind="stable")[:best]  # rows of proj, best first
        else:
            _, v = self._variance(gp, atlas, samples)
            proj = project_to_surface(gp, samples[np.argsort(-v, kind="stable")[:best]],
                                      parent.normal, p.projection)
            v_centre = None
            rows = np.arange(proj.points.shape[0])
        ok = proj.converged[rows]
        stats["projection_failures"] += int(rows.size - np.count_nonzero(ok))
        rows = rows[ok]
        if rows.size:
            inside = atlas.inside_others(proj.points[rows], exclude=j)
            stats["projected_inside_other_chart"] += int(np.count_nonzero(inside))
            rows = rows[~inside]
        if rows.size and v_centre is None:  # the candidates left, in one pass
            v_centre = np.full(proj.points.shape[0], np.nan)
            v_centre[rows] = self._variance(gp, atlas, proj.points[rows])[1]
        for i in rows.tolist():
            chart, _status = chart_from_values(atlas.n, j, proj.points[i], proj.values[i],
                                              proj.gradients[i], float(v_centre[i]), p,
                                              gp.amplitude_)
            if chart is not None:
                return chart
            stats["degenerate_normals"] += 1
        return self._failed_expansion(atlas, j, stats)

    def _failed_expansion(self, atlas: _Atlas, j: int, stats) -> None:
        atlas.failures[j] += 1
        if atlas.failures[j] >= self.params_.sampling.max_expansion_failures:
            atlas.expandable[j] = False
            stats["charts_exhausted_by_failures"] += 1

    def _expand_reference(self, gp, atlas: _Atlas, j: int, rng, stats) -> Chart | None:
        """:meth:`_expand` step by step, one variance call per chart centre (the slow twin the
        tests compare with; also the ``"projected"`` mode, which needs no second pass)."""
        p = self.params_
        sampling = p.sampling
        parent = atlas.charts[j]
        samples = self._free_samples(atlas, j, rng, stats)
        if samples is None:
            return None
        cand_var = None  # variances at the projected candidates ("projected" mode)
        if sampling.sample_variance == "tangent":
            # Rank on the tangent plane, project only the best few (in one Newton batch).
            _, v = self._variance(gp, atlas, samples)
            samples = samples[np.argsort(-v, kind="stable")[: sampling.projection_candidates]]
        proj = project_to_surface(gp, samples, parent.normal, p.projection)
        candidates = np.arange(samples.shape[0])
        ok = proj.converged[candidates]
        stats["projection_failures"] += int(np.sum(~ok))
        candidates = candidates[ok]
        if candidates.size:
            inside = atlas.inside_others(proj.points[candidates], exclude=j)
            stats["projected_inside_other_chart"] += int(np.sum(inside))
            candidates = candidates[~inside]
        if candidates.size and sampling.sample_variance == "projected":
            _, cand_var = self._variance(gp, atlas, proj.points[candidates])
            rank = np.argsort(-cand_var, kind="stable")
            candidates, cand_var = candidates[rank], cand_var[rank]
        for pos, i in enumerate(candidates):
            centre = proj.points[i]
            if cand_var is None:
                _, var = self._variance(gp, atlas, centre[None, :])
                var = var[0]
            else:
                var = cand_var[pos]
            chart, _status = chart_from_values(atlas.n, j, centre, proj.values[i],
                                              proj.gradients[i], var, p, gp.amplitude_)
            if chart is not None:
                return chart
            stats["degenerate_normals"] += 1
        return self._failed_expansion(atlas, j, stats)

    def _plan(self, status, message, atlas: _Atlas, leaf, frame, goal, t0, stats) -> Plan:
        charts = tuple(atlas.charts)
        parents = np.array([c.parent for c in charts], dtype=np.int64)
        path = []
        i = leaf
        while i is not None and i >= 0 and len(path) <= len(charts):
            path.append(i)
            i = int(parents[i])
        path = np.array(path[::-1], dtype=np.int64)
        pc = [charts[i] for i in path]
        points = frame.to_metres(np.array([c.centre for c in pc]).reshape(-1, 3))
        normals = np.array([c.normal for c in pc]).reshape(-1, 3)
        radii = np.array([c.radius for c in pc]) * frame.scale
        variances = np.array([c.variance for c in pc], dtype=float)
        counts = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in stats.items()
                           if v and k != "iteration_limit")
        full = f"{message} ({len(charts)} charts{'; ' + counts if counts else ''})"
        return Plan(status=status, message=full, charts=charts, parents=parents,
                    path_indices=path, path_points=points, path_normals=normals,
                    path_radii=radii, path_variances=variances, n_charts=len(charts),
                    time_s=time.perf_counter() - t0, time_variance_s=atlas.time_variance,
                    goal=goal, amplitude=self._amplitude, frame=frame, params=self.params_,
                    stats=dict(stats))


def plan_next_touch(model, rng: np.random.Generator, goal,
                    params: AtlasParams | None = None, start=None) -> Plan:
    """One GPAtlasRRT solve: ``AtlasRRT(params).solve(model, rng, goal, start)``."""
    return AtlasRRT(params).solve(model, rng, goal, start=start)
