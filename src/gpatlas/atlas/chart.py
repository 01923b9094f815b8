"""Charts of the GP zero level set and the Newton projection onto it (paper Algorithm 3).

A chart is a local parameterisation of the predicted surface f = 0: a centre on the surface,
the outward unit normal ∇f/‖∇f‖ there, an orthonormal tangent basis (t1, t2) and a radius that
shrinks where the surface is uncertain (ALGORITHM.md §3). Everything in this module works in the
**normalised frame** of the shape model (``ShapeModel.gp_``); the planner converts to metres.

New chart centres are found by projecting a tangent-plane sample back onto f = 0 along the
chart normal (the paper's "stay on the normal line" condition) with a guarded, vectorised Newton
iteration. Failures are status codes, never exceptions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from gpatlas._validate import as_points
from gpatlas.atlas.params import AtlasParams, Projection, RadiusRule
from gpatlas.geometry import unit_rows

__all__ = [
    "CONVERGED",
    "DEGENERATE",
    "LEFT_DOMAIN",
    "MAX_ITERATIONS",
    "STALLED",
    "Chart",
    "ProjectionResult",
    "ProjectionStatus",
    "chart_from_values",
    "chart_radius",
    "make_chart",
    "project_to_surface",
    "tangent_basis",
    "value_and_gradient",
]


class ProjectionStatus(IntEnum):
    """Outcome of projecting one sample onto f = 0."""

    CONVERGED = 0  #: |f| < Projection.tol
    MAX_ITERATIONS = 1  #: iteration bound reached without convergence
    LEFT_DOMAIN = 2  #: |t| > Projection.max_distance or outside the ball of domain_radius
    DEGENERATE = 3  #: |∇f · d| < min_gradient_norm: the line is (nearly) tangent to a level set
    STALLED = 4  #: |f| stopped decreasing: the line (probably) misses the surface


CONVERGED = ProjectionStatus.CONVERGED
MAX_ITERATIONS = ProjectionStatus.MAX_ITERATIONS
LEFT_DOMAIN = ProjectionStatus.LEFT_DOMAIN
DEGENERATE = ProjectionStatus.DEGENERATE
STALLED = ProjectionStatus.STALLED


# --------------------------------------------------------------------------- geometry
def tangent_basis(normals) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal tangent vectors for unit normals, row-wise.

    The reference axis of each row is the coordinate axis least aligned with its normal, so
    the construction is well conditioned for every direction (|e · n| ≤ 1/√3). (t1, t2, n) is
    a right-handed orthonormal frame.

    Parameters
    ----------
    normals : (m, 3) float
        Unit (or at least non-zero) normals; a single (3,) normal is accepted.

    Returns
    -------
    t1, t2 : (m, 3) float
    """
    n = as_points(normals, "normals")
    n, norms = unit_rows(n)
    if np.any(norms < 1e-12):
        raise ValueError(f"normals contains {int(np.sum(norms < 1e-12))} zero vector(s)")
    return _tangent_basis_unit(n)


def _tangent_basis_unit(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``tangent_basis`` for already validated unit normals (m, 3)."""
    rows = np.arange(len(n))
    axis = np.argmin(np.abs(n), axis=1)
    # t1 = e − (e·n) n for the reference axis e, normalised; e·n is the axis component of n.
    t1 = -n[rows, axis][:, None] * n
    t1[rows, axis] += 1.0
    t1 /= np.sqrt(np.einsum("ij,ij->i", t1, t1))[:, None]
    t2 = np.empty_like(n)  # n × t1, written out (np.cross has a large fixed cost)
    t2[:, 0] = n[:, 1] * t1[:, 2] - n[:, 2] * t1[:, 1]
    t2[:, 1] = n[:, 2] * t1[:, 0] - n[:, 0] * t1[:, 2]
    t2[:, 2] = n[:, 0] * t1[:, 1] - n[:, 1] * t1[:, 0]
    return t1, t2


def chart_radius(variance, rule: RadiusRule) -> np.ndarray | float:
    """Chart radius from the variance at its centre (the original code's rule, vectorised).

    ρ = ``rule.intercept`` − ``rule.slope`` · V, clipped to [``rule.min``, ``rule.max``];
    ρ = ``rule.min`` if V > ``rule.high_variance_threshold`` and ρ = ``rule.max`` if V < 0.
    The paper's values: ρ = 0.2 − 0.3 V, 0.01 above 0.5, 0.3 below 0 (normalised units).

    Parameters
    ----------
    variance : float or (m,) float
    rule : RadiusRule
        ``AtlasParams.radius``.

    Returns
    -------
    float or (m,) float, same shape as ``variance``
    """
    v = np.asarray(variance, dtype=float)
    if not np.all(np.isfinite(v)):
        raise ValueError("variance contains NaN or inf")
    rho = np.clip(rule.intercept - rule.slope * v, rule.min, rule.max)
    rho = np.where(v > rule.high_variance_threshold, rule.min, rho)
    rho = np.where(v < 0.0, rule.max, rho)
    return float(rho) if rho.ndim == 0 else rho


# --------------------------------------------------------------------------- chart
@dataclass(frozen=True, eq=False)
class Chart:
    """One chart of the atlas, in the normalised frame.

    Parameters
    ----------
    index : int
        Position in the atlas (creation order).
    parent : int
        Index of the chart it grew from, -1 for the root.
    centre : (3,) float
        A point with f ≈ 0.
    normal : (3,) float
        Outward unit normal ∇f/‖∇f‖ at the centre.
    t1, t2 : (3,) float
        Orthonormal tangent basis, (t1, t2, normal) right-handed.
    radius : float
        ρ from ``chart_radius``.
    variance : float
        GP variance at the centre.
    f_value : float
        |f| at the centre (the projection residual).
    gradient_norm : float
        ‖∇f‖ at the centre (normalised units): with the variance it says how far the surface
        can move there (σ_s = σ_f / ‖∇f‖).
    """

    index: int
    parent: int
    centre: np.ndarray
    normal: np.ndarray
    t1: np.ndarray
    t2: np.ndarray
    radius: float
    variance: float
    f_value: float
    gradient_norm: float = float("nan")

    def __post_init__(self):
        for name in ("centre", "normal", "t1", "t2"):
            arr = np.array(getattr(self, name), dtype=float).reshape(3)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "index", int(self.index))
        object.__setattr__(self, "parent", int(self.parent))
        for name in ("radius", "variance", "f_value", "gradient_norm"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def to_dict(self) -> dict:
        """JSON-able dict (normalised frame)."""
        return {"index": self.index, "parent": self.parent, "centre": self.centre.tolist(),
                "normal": self.normal.tolist(), "t1": self.t1.tolist(), "t2": self.t2.tolist(),
                "radius": self.radius, "variance": self.variance, "f_value": self.f_value,
                "gradient_norm": self.gradient_norm}


def chart_from_values(index: int, parent: int, centre, f_value: float, gradient,
                      variance: float, params: AtlasParams,
                      amplitude: float = 1.0) -> tuple[Chart | None, str]:
    """Build a chart from GP values already computed at its centre.

    The radius rule reads the variance relative to the GP's ``amplitude`` (the variance of a
    unit-amplitude GP, the scale the original's rule was made for), so an estimated amplitude
    rescales the variances without changing the atlas' geometry.

    Returns
    -------
    chart : Chart or None
    status : str
        ``"ok"`` or ``"degenerate_normal"`` (‖∇f‖ < ``params.projection.min_gradient_norm``).
    """
    # Scalar arithmetic: one chart per call, where numpy's per-call overhead dominates.
    gx, gy, gz = (float(c) for c in np.asarray(gradient, dtype=float).reshape(3))
    norm = math.sqrt(gx * gx + gy * gy + gz * gz)
    if not math.isfinite(norm) or norm < params.projection.min_gradient_norm:
        return None, "degenerate_normal"
    normal = (gx / norm, gy / norm, gz / norm)
    t1, t2 = _tangent_basis_one(normal)
    chart = Chart(index=index, parent=parent, centre=centre, normal=normal, t1=t1, t2=t2,
                  radius=_radius_one(float(variance) / amplitude, params.radius),
                  variance=variance, f_value=abs(float(f_value)), gradient_norm=norm)
    return chart, "ok"


def _tangent_basis_one(n: tuple) -> tuple[tuple, tuple]:
    """:func:`_tangent_basis_unit` for one unit normal, in scalar arithmetic (the same
    operations, so the same numbers)."""
    a = min(range(3), key=lambda i: abs(n[i]))  # first least-aligned axis, as np.argmin
    t1 = [-n[a] * c for c in n]
    t1[a] += 1.0
    s = math.sqrt(t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2])
    t1 = (t1[0] / s, t1[1] / s, t1[2] / s)
    t2 = (n[1] * t1[2] - n[2] * t1[1], n[2] * t1[0] - n[0] * t1[2], n[0] * t1[1] - n[1] * t1[0])
    return t1, t2


def _radius_one(v: float, rule: RadiusRule) -> float:
    """:func:`chart_radius` for one finite variance, in scalar arithmetic."""
    if not math.isfinite(v):
        raise ValueError("variance contains NaN or inf")
    if v < 0.0:
        return float(rule.max)
    if v > rule.high_variance_threshold:
        return float(rule.min)
    return float(min(max(rule.intercept - rule.slope * v, rule.min), rule.max))


def make_chart(model_gp, point_u, index: int, parent: int,
               params: AtlasParams) -> tuple[Chart | None, str]:
    """Chart at a point of the normalised frame (the point is not projected here).

    Parameters
    ----------
    model_gp : ExactGP
        The shape model's GP (``ShapeModel.gp_``).
    point_u : (3,) float
        Chart centre, normalised frame (normally a converged projection).
    index, parent : int
    params : AtlasParams

    Returns
    -------
    chart : Chart or None
    status : str
        ``"ok"`` or ``"degenerate_normal"``.
    """
    x = as_points(point_u, "point_u", allow_empty=False)
    if x.shape[0] != 1:
        raise ValueError(f"point_u must be a single point, got {x.shape[0]}")
    f, var = model_gp.predict(x)
    g = model_gp.gradient(x)
    return chart_from_values(index, parent, x[0], f[0], g[0], var[0], params,
                             model_gp.amplitude_)


# --------------------------------------------------------------------------- projection
def value_and_gradient(gp, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GP mean (m,) and its gradient (m, 3) at ``U`` (uses the fused fast path if present)."""
    fused = getattr(gp, "mean_and_gradient", None)
    if fused is not None:
        return fused(U)
    return gp.predict(U, return_variance=False), gp.gradient(U)


@dataclass(frozen=True, eq=False)
class ProjectionResult:
    """Result of ``project_to_surface`` (normalised frame).

    Parameters
    ----------
    points : (k, 3) float
        Projected points; for rows that did not converge, the last iterate.
    status : (k,) int
        ``ProjectionStatus`` codes.
    iterations : (k,) int
        Newton steps taken.
    values : (k,) float
        f at ``points`` (NaN for ``LEFT_DOMAIN`` rows, whose last iterate was not evaluated).
    gradients : (k, 3) float
        ∇f at ``points`` for converged rows (NaN elsewhere).
    """

    points: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    values: np.ndarray
    gradients: np.ndarray

    @property
    def converged(self) -> np.ndarray:
        """(k,) bool."""
        return self.status == CONVERGED


def project_to_surface(gp, samples_u, line_directions,
                       params: Projection) -> ProjectionResult:
    """Project samples onto f = 0 along lines, with a guarded Newton iteration.

    Each sample s moves on the line x = s + t·d only: t ← t − f(x) / (∇f(x) · d), the step
    clipped to ±``params.max_step``, until |f| < ``params.tol``. A row fails with
    ``DEGENERATE`` when |∇f · d| < ``min_gradient_norm``, ``LEFT_DOMAIN`` when |t| exceeds
    ``max_distance`` or ‖x‖ exceeds ``domain_radius``, ``STALLED`` when the best |f| of the row
    has not dropped by 1 % for ``stall_iterations`` consecutive steps (a line that misses the
    surface makes Newton bounce around a positive minimum of |f|), and ``MAX_ITERATIONS``
    after ``max_iterations`` steps. All rows are iterated together (one GP call per iteration
    on the still-active rows).

    Parameters
    ----------
    gp : ExactGP
        Fitted GP in the normalised frame.
    samples_u : (k, 3) float
        Starting points (normalised frame).
    line_directions : (k, 3) or (3,) float
        Line directions (normalised internally), e.g. the chart normal.
    params : Projection
        ``AtlasParams.projection``.

    Returns
    -------
    ProjectionResult
    """
    s = as_points(samples_u, "samples_u")
    k = s.shape[0]
    d = np.asarray(line_directions, dtype=float)
    if d.ndim == 1:  # one direction for every row (the chart normal): normalise it once
        d = d.reshape(1, 3)
    if not np.all(np.isfinite(d)):
        raise ValueError("line_directions contains NaN or inf")
    d, dn = unit_rows(d)
    if (dn < 1e-12).any():
        raise ValueError(f"line_directions contains {int(np.sum(dn < 1e-12))} zero vector(s)")
    d = np.broadcast_to(d, (k, 3))
    evaluate = getattr(gp, "mean_and_gradient", None) or (lambda U: value_and_gradient(gp, U))
    x = s.copy()
    t = np.zeros(k)
    status = np.full(k, int(MAX_ITERATIONS), dtype=np.int8)
    iterations = np.zeros(k, dtype=np.int32)
    values = np.full(k, np.nan)
    grads = np.full((k, 3), np.nan)
    best = np.full(k, np.inf)  # smallest |f| seen per row
    stall = np.zeros(k, dtype=np.int32)  # consecutive steps without 1 % progress on it
    active = np.arange(k)
    tol, max_step, min_gd = params.tol, params.max_step, params.min_gradient_norm
    max_t, max_r2 = params.max_distance, params.domain_radius**2
    for it in range(params.max_iterations + 1):
        if active.size == 0:
            break
        f, g = evaluate(x[active])
        values[active] = f
        af = np.abs(f)
        done = af < tol
        if done.any():
            idx = active[done]
            status[idx] = CONVERGED
            grads[idx] = g[done]
            keep = ~done
            active, f, af, g = active[keep], f[keep], af[keep], g[keep]
        if it == params.max_iterations or active.size == 0:
            break
        best_a = best[active]
        progress = af < 0.99 * best_a
        best[active] = np.minimum(best_a, af)
        stall_a = np.where(progress, 0, stall[active] + 1)
        stall[active] = stall_a
        stalled = stall_a >= params.stall_iterations
        if stalled.any():
            status[active[stalled]] = STALLED
            keep = ~stalled
            active, f, g = active[keep], f[keep], g[keep]
        da = d[active]
        gd = np.einsum("ij,ij->i", g, da)
        degenerate = np.abs(gd) < min_gd
        if degenerate.any():
            status[active[degenerate]] = DEGENERATE
            keep = ~degenerate
            active, f, gd, da = active[keep], f[keep], gd[keep], da[keep]
        ta = t[active] + np.clip(-f / gd, -max_step, max_step)
        t[active] = ta
        xa = s[active] + ta[:, None] * da
        x[active] = xa
        iterations[active] += 1
        left = (np.abs(ta) > max_t) | (np.einsum("ij,ij->i", xa, xa) > max_r2)
        if left.any():
            status[active[left]] = LEFT_DOMAIN
            values[active[left]] = np.nan
            active = active[~left]
    return ProjectionResult(points=x, status=status, iterations=iterations, values=values,
                            gradients=grads)
