"""Strategies: turn the current shape model into the next tactile action.

A strategy is a small class with a ``name`` and ``propose(model, rng, goal)`` (a
:class:`~gpatlas.atlas.goal.Goal`, or a number: a variance target) returning a
:class:`Proposal`. Adding one is one class registered in ``STRATEGIES``. Strategies see only the
model (never the object).

With a tolerance goal a strategy that finds every point of the predicted surface known checks
the whole 95 % band (:func:`gpatlas.gp.band.band_check`) before it declares convergence: where
the band reaches farther than the tolerance from the predicted surface — a surface the model has
not imagined may lie there — it pokes through the band's boundary along −∇μ.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gpatlas.actions import Poke, Slide
from gpatlas.atlas.chart import project_to_surface
from gpatlas.atlas.goal import Goal, as_goal
from gpatlas.atlas.params import Projection
from gpatlas.atlas.planner import AtlasParams, AtlasRRT, Plan
from gpatlas.geometry import unit_rows
from gpatlas.gp.band import BandParams, band_check
from gpatlas.gp.surface import SurfaceParams, extract_surface

#: Spacing of the waypoints of a slide on from a root solution (``Roots.slide_on_m``), metres.
SLIDE_ON_SPACING_M = 0.01

__all__ = [
    "STRATEGIES",
    "AtlasPoke",
    "AtlasSlide",
    "MaxVariance",
    "Proposal",
    "RandomPoke",
    "SurfaceSamples",
    "make_strategy",
    "predicted_surface_samples",
]


@dataclass(frozen=True)
class Proposal:
    """What a strategy proposes.

    Parameters
    ----------
    action : Poke or Slide or None
        None when the strategy finds nothing left to touch (``converged``) or failed.
    converged : bool
        True when no point of the predicted surface it examined is above the goal (and, for
        a tolerance, the whole band lies within it).
    max_variance : float
        The largest variance the strategy saw on the predicted surface (nan if unknown).
    plan : Plan or None
        The atlas of an atlas strategy (for reports).
    status : str
        The planner's status, or ``"ok"``/``"converged"``/``"failed"`` for the others;
        ``"band"`` for a poke through the band's boundary.
    time_s : float
    """

    action: Poke | Slide | None
    converged: bool
    max_variance: float
    plan: Plan | None = None
    status: str = "ok"
    time_s: float = 0.0


@dataclass(frozen=True)
class SurfaceSamples:
    """Points of the predicted surface f = 0 (metres) with their outward normals, variance and
    ‖∇f‖ (per metre)."""

    points: np.ndarray
    normals: np.ndarray
    variances: np.ndarray
    gradient_norms: np.ndarray


def predicted_surface_samples(model, resolution: int = 40) -> SurfaceSamples:
    """Vertices of the marching-cubes surface of the GP mean, with GP normals and variance.

    The same surface (at the run's resolution) is what ``result.json`` reports on, so a
    strategy that stops when every vertex is below the target agrees with ``max_variance``.
    """
    mesh = extract_surface(model, SurfaceParams(resolution=resolution))
    if len(mesh.faces) == 0:
        return SurfaceSamples(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    normals, norms = model.normal(mesh.vertices)
    good = norms > 0
    return SurfaceSamples(mesh.vertices[good], normals[good],
                          np.asarray(mesh.vertex_attributes["variance"])[good], norms[good])


def band_poke(model, goal: Goal, pick, band: BandParams | None = None) -> Poke | None:
    """A poke through the band's boundary where it reaches farther than the goal's tolerance
    from the predicted surface, along −∇μ (from outside, through the predicted surface), or
    None when the whole band lies within it (or the goal is a variance target).

    Parameters
    ----------
    model : ShapeModel
    goal : Goal
    pick : callable
        ``pick(distances) -> index`` among the boundary vertices beyond the tolerance.
    band : BandParams, optional
    """
    if not goal.is_tolerance:
        return None
    check = band_check(model, band)
    far = np.flatnonzero(check.distance_m > goal.tolerance_m)
    if far.size == 0:
        return None
    i = far[pick(check.distance_m[far])]
    direction = check.approach[i]
    if not np.any(direction):  # flat mean: head for the frame's centre
        direction = model.frame_.centre - check.boundary[i]
    return Poke(check.boundary[i], direction)


class _SurfaceStrategy:
    """Shared code of the strategies that pick a point of the sampled predicted surface."""

    name = "surface"

    def __init__(self, resolution: int = 40):
        self.resolution = resolution

    def _pick(self, excess: np.ndarray, rng) -> int:
        """Which of the candidates (their excess over the goal) to touch."""
        raise NotImplementedError

    def propose(self, model, rng: np.random.Generator, goal) -> Proposal:
        t0 = time.perf_counter()
        goal = as_goal(goal)
        samples = predicted_surface_samples(model, self.resolution)
        if len(samples.variances) == 0:
            return Proposal(None, False, float("nan"), status="failed",
                            time_s=time.perf_counter() - t0)
        vmax = float(samples.variances.max())
        excess = goal.excess(samples.variances, samples.gradient_norms, model.gp_.amplitude_)
        if np.all(excess <= 1.0):
            poke = band_poke(model, goal, lambda d: self._pick(d, rng))
            converged = poke is None
            return Proposal(poke, converged, vmax, status="converged" if converged else "band",
                            time_s=time.perf_counter() - t0)
        i = self._pick(excess, rng)
        action = Poke(samples.points[i], -samples.normals[i])
        return Proposal(action, False, vmax, time_s=time.perf_counter() - t0)


class RandomPoke(_SurfaceStrategy):
    """The paper's baseline: poke a uniformly random point of the predicted surface."""

    name = "random"

    def _pick(self, excess, rng):
        return int(rng.integers(len(excess)))


class MaxVariance(_SurfaceStrategy):
    """Poke the point of the predicted surface farthest above the goal (the highest variance
    for a variance target; no atlas)."""

    name = "max-variance"

    def _pick(self, excess, rng):
        return int(np.argmax(excess))


class _AtlasStrategy:
    name = "atlas"

    def __init__(self, atlas_params: AtlasParams | None = None):
        self.atlas_params = atlas_params

    def _action(self, plan: Plan, model):
        raise NotImplementedError

    def propose(self, model, rng: np.random.Generator, goal) -> Proposal:
        t0 = time.perf_counter()
        goal = as_goal(goal)
        plan = AtlasRRT(self.atlas_params).solve(model, rng, goal)
        vmax = float(np.max([c.variance for c in plan.charts])) if plan.charts else float("nan")
        if plan.status == "solution":
            return Proposal(self._action(plan, model), False, vmax, plan, plan.status,
                            time.perf_counter() - t0)
        if plan.status == "converged":
            poke = band_poke(model, goal, np.argmax)  # the band's farthest reach
            if poke is not None:
                return Proposal(poke, False, vmax, plan, "band", time.perf_counter() - t0)
        return Proposal(None, plan.status == "converged", vmax, plan, plan.status,
                        time.perf_counter() - t0)


class AtlasPoke(_AtlasStrategy):
    """GPAtlasRRT single poke: touch the high-variance leaf along its normal."""

    name = "atlas-poke"

    def _action(self, plan: Plan, model):
        return Poke(plan.path_points[-1], -plan.path_normals[-1])


class AtlasSlide(_AtlasStrategy):
    """GPAtlasRRT sliding: follow the path of charts from the root to the leaf."""

    name = "atlas-slide"

    def _action(self, plan: Plan, model):
        points, normals = plan.path_points, plan.path_normals
        if len(points) == 1:
            params = self.atlas_params or AtlasParams()
            on = slide_on(model, points[0], params.roots.slide_on_m, params.projection,
                          params.roots.slide_on_min_m)
            if on is None:
                return Poke(points[0], -normals[0])
            points, normals = np.vstack([points, on[0]]), np.vstack([normals, on[1]])
        return Slide(points, -normals)


def slide_on(model, target, length_m: float, projection: Projection,
             min_distance_m: float = 0.0):
    """Waypoints of a slide on from ``target`` (3,) metres, ``length_m`` away from the
    model's training surface point nearest to it: points every ``SLIDE_ON_SPACING_M`` on that
    point's chord through the target, continued (the target excluded), projected onto f = 0
    along ∇f; those that do not converge are left out (``Roots.slide_on_m``).

    Parameters
    ----------
    model : ShapeModel (fitted)
    target : (3,) float, metres
        The root solution, on the predicted surface.
    length_m : float
        How far to slide on from it (metres).
    projection : Projection
        The planner's projection parameters (``AtlasParams.projection``).
    min_distance_m : float
        Nothing to slide on to when the nearest datum is nearer than this to the target
        (``Roots.slide_on_min_m``): no direction away from it.

    Returns
    -------
    (points (k, 3), outward unit normals (k, 3)) in metres, or None when there is nothing to
    slide to (``length_m`` 0, the nearest datum within ``min_distance_m`` of the target or
    at it, no projection converged).
    """
    data = model.surface_points_
    if length_m <= 0 or len(data) == 0:
        return None
    away = target - data[np.argmin(np.linalg.norm(data - target, axis=1))]
    distance = float(np.linalg.norm(away))
    if distance == 0.0 or distance < min_distance_m:
        return None
    steps = int(np.ceil(length_m / SLIDE_ON_SPACING_M))
    chord = target + np.linspace(0.0, length_m, steps + 1)[1:, None] * (away / distance)
    frame = model.frame_
    u = frame.to_normalised(chord)
    result = project_to_surface(model.gp_, u, model.gp_.gradient(u), projection)
    ok = result.converged
    if not np.any(ok):
        return None
    normals, _ = unit_rows(result.gradients[ok])
    return frame.to_metres(result.points[ok]), normals


STRATEGIES = {cls.name: cls for cls in (AtlasSlide, AtlasPoke, RandomPoke, MaxVariance)}


def make_strategy(name: str, atlas_params: AtlasParams | None = None):
    """Build a strategy by name; unknown names raise ``ValueError`` listing the valid ones."""
    try:
        cls = STRATEGIES[name]
    except KeyError:
        raise ValueError(f"unknown strategy {name!r}; choose one of "
                         f"{', '.join(STRATEGIES)}") from None
    if issubclass(cls, _AtlasStrategy):
        return cls(atlas_params=atlas_params)
    return cls()
