"""Parameters of GPAtlasRRT (paper Algorithm 3), one group per concern.

:class:`AtlasParams` holds five groups: the chart radius rule (:class:`RadiusRule`), how a
chart is expanded (:class:`Sampling`), the Newton projection onto f = 0
(:class:`Projection`), the budgets (:class:`Limits`) and where trees are rooted
(:class:`Roots`). Lengths are in the shape model's normalised frame. The variance target is
not a planner parameter: it is the goal of each solve (``AtlasRRT.solve(model, rng,
variance_target)``), checked by :data:`VARIANCE_TARGET`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gpatlas._params import Integer, Nested, Options, Ordered, Params, Real, param

__all__ = ["VARIANCE_TARGET", "AtlasParams", "Limits", "Projection", "RadiusRule", "Roots",
           "Sampling"]

#: The constraint of a variance target V_max (the goal of a solve, and
#: ``StopCriteria.variance_target``): a finite variance > 0.
VARIANCE_TARGET = Real(low=0, closed="neither")

_POSITIVE = Real(low=0, closed="neither")


@dataclass(frozen=True)
class RadiusRule(Params):
    """The chart radius as a function of the variance V at its centre (``chart_radius``).

    ρ = ``intercept`` − ``slope`` · V, clipped to [``min``, ``max``]; ρ = ``min`` above
    ``high_variance_threshold`` and ρ = ``max`` for V < 0. The defaults are the original
    code's: ρ = 0.2 − 0.3 V, 0.01 above 0.5, 0.3 below 0 (ALGORITHM.md §3).

    Parameters
    ----------
    intercept : float
        ρ at V = 0 (before the clip), > 0.
    slope : float
        How fast ρ shrinks with V, >= 0.
    high_variance_threshold : float
        Above this variance ρ = ``min``.
    min, max : float
        Clamps of ρ, 0 < ``min`` <= ``max``.
    """

    intercept: float = param(0.2, _POSITIVE)
    slope: float = param(0.3, Real(low=0))
    high_variance_threshold: float = param(0.5, Real())
    min: float = param(0.01, _POSITIVE)
    max: float = param(0.3, _POSITIVE)

    _relations = (Ordered("min", "max"),)


@dataclass(frozen=True)
class Sampling(Params):
    """How a chart is expanded: which chart, how many samples where, and how failures count.

    Parameters
    ----------
    samples_per_radius : float
        Expansion samples per unit radius: ceil(``samples_per_radius`` · ρ) (the code: 200).
    min_samples : int
        Lower bound on the number of expansion samples (1: no bound beyond the code's).
    annulus_inner_fraction : float
        Samples are area-uniform on the annulus [fraction·ρ, ρ] of the tangent disc, in
        [0, 1) (the code: √0.8; the paper writes 0.8).
    expansion_bias : float
        Probability to expand a uniformly random *older* expandable chart instead of the
        newest expandable one, in [0, 1] (the code: 0.4).
    sample_variance : {"tangent", "projected"}
        Where the variance that ranks the samples is evaluated: on the tangent plane before
        projection (as the original code) or at the projected point (as the paper writes).
    projection_candidates : int
        In ``"tangent"`` mode, how many of the best free samples are projected (together, in
        one vectorised Newton run) so that a failed projection falls back on the next best.
    max_expansion_failures : int
        A chart that had free samples but produced no child this many times is marked
        non-expandable (a chart without any free sample is marked at once, as in the paper).
    failure_radius_shrink : float
        After each such failure the chart's next samples are drawn on its annulus scaled by
        this factor, in (0, 1] (1: never, as the original; < 1 helps on thin parts and sharp
        rims, where samples near ρ have no surface under them along the normal).
    """

    samples_per_radius: float = param(200.0, _POSITIVE)
    min_samples: int = param(1, Integer(low=1))
    annulus_inner_fraction: float = param(math.sqrt(0.8), Real(0, 1, closed="left"))
    expansion_bias: float = param(0.4, Real(0, 1))
    sample_variance: str = param("tangent", Options("tangent", "projected"))
    projection_candidates: int = param(3, Integer(low=1))
    max_expansion_failures: int = param(3, Integer(low=1))
    failure_radius_shrink: float = param(1.0, Real(0, 1, closed="right"))


@dataclass(frozen=True)
class Projection(Params):
    """The guarded Newton projection of a sample onto f = 0 along a line
    (``project_to_surface``).

    Parameters
    ----------
    tol : float
        Newton stops when |f| < this (f is unitless; ‖∇f‖ ≈ 0.1–0.7 per normalised unit).
    max_iterations : int
        Newton iteration bound (``MAX_ITERATIONS``).
    stall_iterations : int
        A projection whose best |f| has not dropped by 1 % for this many consecutive steps
        stops as ``STALLED`` (its line misses the surface).
    max_step : float
        Largest Newton step along the line.
    max_distance : float
        A projection that moves farther than this along its line has left the chart
        (``LEFT_DOMAIN``).
    domain_radius : float
        A projection that leaves the ball of this radius around the frame origin has failed
        (the prior sphere is at 2).
    min_gradient_norm : float
        |∇f · d| below this is a degenerate line (``DEGENERATE``); ‖∇f‖ below it, at a chart
        centre or a root candidate, a degenerate normal.
    """

    tol: float = param(1e-4, _POSITIVE)
    max_iterations: int = param(30, Integer(low=1))
    stall_iterations: int = param(4, Integer(low=1))
    max_step: float = param(0.1, _POSITIVE)
    max_distance: float = param(0.3, _POSITIVE)
    domain_radius: float = param(1.9, _POSITIVE)
    min_gradient_norm: float = param(1e-3, _POSITIVE)


@dataclass(frozen=True)
class Limits(Params):
    """Budgets of one solve; reaching one without a solution gives status ``"budget"``.

    Parameters
    ----------
    max_charts : int
        Atlas size limit (the code: 300).
    max_iterations : int
        Limit on expansion attempts, >= ``max_charts``.
    max_trees : int
        When every chart is exhausted without a solution, a new tree is rooted where the
        predicted surface is uncovered and above the target (:class:`Roots`), up to this many
        trees in all. ``"converged"`` then means that no chart *and no uncovered point of the
        predicted surface* exceeds the target. 1 is the original: a single tree, whose
        exhaustion (often after a few failed projections at a rim or a thin part) is reported
        as convergence although most of the surface was never seen.
    """

    max_charts: int = param(300, Integer(low=1))
    max_iterations: int = param(3000, Integer(low=1))
    max_trees: int = param(8, Integer(low=1))

    _relations = (Ordered("max_charts", "max_iterations"),)


@dataclass(frozen=True)
class Roots(Params):
    """Where the trees of the atlas are rooted.

    Parameters
    ----------
    rule : {"random_surface_point"}
        The first root grows from a random training surface point of the model (camera or
        touch data, never ground truth), projected onto f = 0 along ∇f (unless ``solve`` is
        given a start point).
    attempts : int
        Random points tried for a root (all projected in one batch).
    coverage_resolution : int
        Marching-cubes grid (points per axis) of the GP mean surface on which later roots are
        sought: a random vertex that no chart covers and whose variance exceeds the target.
    focus : float in [0, 1)
        Touch where the model is least sure: a chart (or an uncovered vertex, for a new
        root) is a solution only if, besides not being known by the goal, its GP variance is
        at least ``focus`` × the largest variance on the predicted surface (at
        ``focus_vertices`` evenly spread vertices of the coverage surface). When nothing
        there is left, the original rule applies within the same solve: the first chart not
        known by the goal. 0: always the original rule, however sure the model is there
        (the ``paper`` preset). Default 0.5: under the default tolerance goal the original
        rule's first charts lie beside the data; with the focus, 20 touches end with a
        lower mean error in 65 of 72 runs (issue #12, docs/BENCHMARKS.md).
    focus_vertices : int
        Vertices at which that largest variance is estimated.
    slide_on_m : float
        When the solution is a tree's root — a path of one chart, so an ``atlas-slide``
        would be a single poke (a later tree's root on an uncovered part of the predicted
        surface usually is) — slide on from it this far (metres), away from the training
        surface point nearest to it: waypoints every centimetre on that point's chord
        through the root, continued, projected onto f = 0 along ∇f. 0: poke it (the
        original, and the ``paper`` preset). Default 5 cm: after 50 touches a lower mean
        error in 27 of 36 runs (atlas-slide, both object sets, two seeds; sliding in from
        the known side instead was worse, issue #12, docs/BENCHMARKS.md).
    slide_on_min_m : float
        A root nearer than this (metres) to its nearest training surface point gives no
        direction to slide on in (the data's noise is about a millimetre): it is poked.
        Default 2 mm; with 1 cm (before) a fifth of atlas-slide's touches were such pokes,
        most of them at roots 5–10 mm from a datum, and sliding on from those too lowered
        the error after 50 touches in 34 of 54 runs (issue #12, docs/BENCHMARKS.md).
    """

    rule: str = param("random_surface_point", Options("random_surface_point"))
    attempts: int = param(10, Integer(low=1))
    coverage_resolution: int = param(32, Integer(low=8))
    focus: float = param(0.5, Real(0, 1, closed="left"))
    focus_vertices: int = param(500, Integer(low=1))
    slide_on_m: float = param(0.05, Real(0, None))
    slide_on_min_m: float = param(0.002, Real(0, None))


@dataclass(frozen=True)
class AtlasParams(Params):
    """Parameters of GPAtlasRRT, in groups. The defaults are the ``default`` preset's (the
    benchmarked one, docs/BENCHMARKS.md): the original's values with a forest of up to 8
    trees; :meth:`paper` is the original's single tree.

    Change one value with a dotted name: ``params.with_(**{"limits.max_charts": 40})``.

    Parameters
    ----------
    radius : RadiusRule
        Chart radius from the variance at its centre.
    sampling : Sampling
        Expansion: chart choice, samples on the tangent annulus, their ranking, failures.
    projection : Projection
        Newton projection of samples (and root candidates) onto f = 0.
    limits : Limits
        Chart, iteration and tree budgets.
    roots : Roots
        Where trees are rooted.
    """

    radius: RadiusRule = param(constraint=Nested(RadiusRule))
    sampling: Sampling = param(constraint=Nested(Sampling))
    projection: Projection = param(constraint=Nested(Projection))
    limits: Limits = param(constraint=Nested(Limits))
    roots: Roots = param(constraint=Nested(Roots))

    @classmethod
    def paper(cls) -> AtlasParams:
        """The original code's behaviour (ALGORITHM.md §3–4): variance ranked on the tangent
        plane, ρ = 0.2 − 0.3 V clamped, ceil(200 ρ) samples on the √0.8ρ..ρ annulus, bias 0.4,
        300 charts, a single tree (with a Newton projection instead of the original's stalled
        gradient descent). Every value is spelled out so that a change of the class defaults
        never changes this preset."""
        return cls(
            radius=RadiusRule(intercept=0.2, slope=0.3, high_variance_threshold=0.5,
                              min=0.01, max=0.3),
            sampling=Sampling(samples_per_radius=200.0, min_samples=1,
                              annulus_inner_fraction=math.sqrt(0.8), expansion_bias=0.4,
                              sample_variance="tangent", projection_candidates=3,
                              max_expansion_failures=3, failure_radius_shrink=1.0),
            projection=Projection(tol=1e-4, max_iterations=30, stall_iterations=4,
                                  max_step=0.1, max_distance=0.3, domain_radius=1.9,
                                  min_gradient_norm=1e-3),
            limits=Limits(max_charts=300, max_iterations=3000, max_trees=1),
            roots=Roots(rule="random_surface_point", attempts=10, coverage_resolution=32,
                        focus=0.0, focus_vertices=500, slide_on_m=0.0,
                        slide_on_min_m=0.002),
        )
