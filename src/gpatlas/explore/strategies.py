"""Strategies: turn the current shape model into the next tactile action.

A strategy is a small class with a ``name`` and ``propose(model, rng, variance_target)``
returning a :class:`Proposal`. Adding one is one class registered in ``STRATEGIES``.
Strategies see only the model (never the object).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gpatlas.actions import Poke, Slide
from gpatlas.atlas.planner import AtlasParams, AtlasRRT, Plan
from gpatlas.gp.surface import SurfaceParams, extract_surface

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
        True when no point of the predicted surface it examined has variance above the target.
    max_variance : float
        The largest variance the strategy saw on the predicted surface (nan if unknown).
    plan : Plan or None
        The atlas of an atlas strategy (for reports).
    status : str
        The planner's status, or ``"ok"``/``"converged"``/``"failed"`` for the others.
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
    """Points of the predicted surface f = 0 (metres) with their outward normals and variance."""

    points: np.ndarray
    normals: np.ndarray
    variances: np.ndarray


def predicted_surface_samples(model, resolution: int = 40) -> SurfaceSamples:
    """Vertices of the marching-cubes surface of the GP mean, with GP normals and variance.

    The same surface (at the run's resolution) is what ``result.json`` reports on, so a
    strategy that stops when every vertex is below the target agrees with ``max_variance``.
    """
    mesh = extract_surface(model, SurfaceParams(resolution=resolution))
    if len(mesh.faces) == 0:
        return SurfaceSamples(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    normals, norms = model.normal(mesh.vertices)
    good = norms > 0
    return SurfaceSamples(mesh.vertices[good], normals[good],
                          np.asarray(mesh.vertex_attributes["variance"])[good])


class _SurfaceStrategy:
    """Shared code of the strategies that pick a point of the sampled predicted surface."""

    name = "surface"

    def __init__(self, resolution: int = 40):
        self.resolution = resolution

    def _pick(self, samples: SurfaceSamples, rng, variance_target: float) -> int:
        raise NotImplementedError

    def propose(self, model, rng: np.random.Generator, variance_target: float) -> Proposal:
        t0 = time.perf_counter()
        samples = predicted_surface_samples(model, self.resolution)
        if len(samples.variances) == 0:
            return Proposal(None, False, float("nan"), status="failed",
                            time_s=time.perf_counter() - t0)
        vmax = float(samples.variances.max())
        if vmax <= variance_target:
            return Proposal(None, True, vmax, status="converged",
                            time_s=time.perf_counter() - t0)
        i = self._pick(samples, rng, variance_target)
        action = Poke(samples.points[i], -samples.normals[i])
        return Proposal(action, False, vmax, time_s=time.perf_counter() - t0)


class RandomPoke(_SurfaceStrategy):
    """The paper's baseline: poke a uniformly random point of the predicted surface."""

    name = "random"

    def _pick(self, samples, rng, variance_target):
        return int(rng.integers(len(samples.variances)))


class MaxVariance(_SurfaceStrategy):
    """Poke the highest-variance point of the predicted surface (no atlas)."""

    name = "max-variance"

    def _pick(self, samples, rng, variance_target):
        return int(np.argmax(samples.variances))


class _AtlasStrategy:
    name = "atlas"

    def __init__(self, atlas_params: AtlasParams | None = None):
        self.atlas_params = atlas_params

    def _action(self, plan: Plan):
        raise NotImplementedError

    def propose(self, model, rng: np.random.Generator, variance_target: float) -> Proposal:
        t0 = time.perf_counter()
        plan = AtlasRRT(self.atlas_params).solve(model, rng, variance_target)
        vmax = float(np.max([c.variance for c in plan.charts])) if plan.charts else float("nan")
        elapsed = time.perf_counter() - t0
        if plan.status == "solution":
            return Proposal(self._action(plan), False, vmax, plan, plan.status, elapsed)
        return Proposal(None, plan.status == "converged", vmax, plan, plan.status, elapsed)


class AtlasPoke(_AtlasStrategy):
    """GPAtlasRRT single poke: touch the high-variance leaf along its normal."""

    name = "atlas-poke"

    def _action(self, plan: Plan):
        return Poke(plan.path_points[-1], -plan.path_normals[-1])


class AtlasSlide(_AtlasStrategy):
    """GPAtlasRRT sliding: follow the path of charts from the root to the leaf."""

    name = "atlas-slide"

    def _action(self, plan: Plan):
        if len(plan.path_points) == 1:
            return Poke(plan.path_points[0], -plan.path_normals[0])
        return Slide(plan.path_points, -plan.path_normals)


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
