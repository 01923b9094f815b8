"""The goal of an exploration: what "the shape is known" means.

Two kinds, as the problem's own (OMPL keeps the goal with the problem, not the planner):

- a **variance target** V_max (the original's): a point of the predicted surface is known when
  the GP variance there, relative to the GP's amplitude (the variance a unit-amplitude GP
  would have: the scale V_max was made for; with fixed hyperparameters the amplitude is 1),
  is at most V_max — a number in units of the implicit function, not of the surface;
- a **tolerance** τ in metres (``StopCriteria.tolerance_m``, ``--tolerance 5mm``; the default
  preset's goal, 5 mm; the ``paper`` preset keeps V_max): a point is known when the
  surface can move at most τ there (z σ_s ≤ τ, with σ_s = σ_f / ‖∇μ‖ the first-order surface
  uncertainty, :func:`gpatlas.gp.band.surface_sigma`), and the exploration is done only when
  the whole 95 % band {|μ| ≤ z σ_f} lies within τ of the predicted surface
  (:func:`gpatlas.gp.band.band_check`), so that a surface the model has not imagined cannot
  hide in it.

For a tolerance, the variance threshold at a point follows from its gradient:
z σ_f / ‖∇μ‖ > τ  ⟺  σ_f² > (τ ‖∇μ‖ / z)², so the planner compares variances as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpatlas._params import POSITIVE, Params, maybe, param
from gpatlas.atlas.params import VARIANCE_TARGET
from gpatlas.gp.band import Z95

__all__ = ["Goal", "as_goal"]


@dataclass(frozen=True)
class Goal(Params):
    """A tolerance, or else a variance target.

    Parameters
    ----------
    variance_target : float
        V_max (:data:`~gpatlas.atlas.params.VARIANCE_TARGET`): the goal when no tolerance is
        given.
    tolerance_m : float or None
        τ, metres; when given it is the goal (and ``variance_target`` is not used).
    z : float
        Standard deviations of the band (1.96: 95 %).
    """

    variance_target: float = param(0.1, VARIANCE_TARGET)
    tolerance_m: float | None = param(None, maybe(POSITIVE))
    z: float = param(Z95, POSITIVE)

    @property
    def is_tolerance(self) -> bool:
        return self.tolerance_m is not None

    def threshold(self, gradient_norm, amplitude: float = 1.0) -> np.ndarray:
        """The variance above which a point is not yet known.

        Parameters
        ----------
        gradient_norm : (n,) float
            ‖∇μ‖ per metre at the points (ignored for a variance target).
        amplitude : float
            The GP's amplitude (``ExactGP.amplitude_``; ignored for a tolerance).

        Returns
        -------
        (n,) float
        """
        g = np.asarray(gradient_norm, dtype=float)
        if self.tolerance_m is None:
            return np.full(g.shape, self.variance_target * amplitude)
        return (self.tolerance_m * g / self.z) ** 2

    def exceeds(self, variance, gradient_norm, amplitude: float = 1.0) -> np.ndarray:
        """Which points are not yet known (variance above :meth:`threshold`)."""
        return np.asarray(variance, dtype=float) > self.threshold(gradient_norm, amplitude)

    def excess(self, variance, gradient_norm, amplitude: float = 1.0) -> np.ndarray:
        """How far above the goal: variance / threshold (> 1 where not yet known)."""
        with np.errstate(divide="ignore"):
            return np.asarray(variance, dtype=float) / self.threshold(gradient_norm, amplitude)

    def describe(self) -> str:
        if self.tolerance_m is not None:
            return f"tolerance {self.tolerance_m * 1e3:g} mm"
        return f"variance target {self.variance_target:g}"


def as_goal(goal) -> Goal:
    """A :class:`Goal`; a number is a variance target (the original's goal)."""
    if isinstance(goal, Goal):
        return goal
    return Goal(variance_target=VARIANCE_TARGET.check(goal, "variance_target"))
