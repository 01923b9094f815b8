"""The shape model: a Gaussian-process implicit surface of one object (paper Algorithm 2).

Data are expressed in a *normalised frame* (centroid subtracted, divided by the largest
centroid distance of the first cloud, so the initial surface data lie in the unit ball), where
the GP is fitted:

- surface points (camera or touch) have target 0,
- prior points on an outer sphere have target +1 (optionally one −1 point at the centroid),
- free-space points the probe passed through have a positive target (or, as an inequality
  f > 0, their Gaussian site), and points known to be inside (``add_inside``) the site of
  f < 0,
- measured surface normals (``add_normals``) are derivative observations: ∇f at the contact
  has the normal's direction and the model's own gradient magnitude there.

Frame policy: the frame is fixed by the first cloud given to ``fit`` and never changes
silently. Adding points only appends to the GP (an incremental Cholesky update). The original
recomputed the normalisation and refitted after every touch; here ``renormalise()`` does that
explicitly, and the model warns (``NumericalWarning``) when data wander far outside the unit ball.

Every query method takes and returns **metres** (in the frame of the input cloud); the GP value
and variance are unitless, the gradient is per metre.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from gpatlas._params import (
    NON_NEGATIVE,
    POSITIVE,
    Boolean,
    Integer,
    Options,
    Ordered,
    Params,
    Real,
    Rule,
    Sequence,
    maybe,
    param,
)
from gpatlas._validate import NumericalWarning, as_points, positive
from gpatlas.geometry import (
    fibonacci_sphere,
    spread_indices,
    unit_rows,
    voxel_downsample_to,
)
from gpatlas.gp.hyper import MarginalLikelihood, fit_hyperparameters
from gpatlas.gp.kernels import KERNELS, Kernel, make_kernel, pairwise_distances
from gpatlas.gp.outside import outside_site
from gpatlas.gp.regression import ExactGP, NotPositiveDefiniteError

__all__ = ["SOURCES", "Frame", "GPParams", "ShapeModel"]

SOURCES = ("camera", "touch", "free", "prior", "normal", "inside")
_SOURCE_CODE = {name: i for i, name in enumerate(SOURCES)}


#: How often a fit recomputes the noise of points given in metres (each refit changes ∇μ;
#: the prototype on the 18 camera views: within 1.7× of the given noise after two).
_METRES_NOISE_PASSES = 2
#: Smallest ‖∇μ‖ (per normalised unit) a noise in metres is converted with, so that no point
#: gets zero noise; ‖∇μ‖ at the camera points is 0.001–0.06 on the campaigns' views.
_MIN_NOISE_GRADIENT = 1e-3
#: Heights of the original's three prior rings, as fractions of the prior radius
#: (z = -4/3, 0, 4/3 at radius 2).
_ORIGINAL_RING_Z = (-2.0 / 3.0, 0.0, 2.0 / 3.0)
#: Fewest training points the cap may allow, and the largest exact factorisation allowed
#: (OpenBLAS crashed at 16,000 points on the development machine).
_MIN_POINTS, _MAX_EXACT_POINTS = 10, 15000


@dataclass(frozen=True)
class GPParams(Params):
    """Parameters of the shape model (Algorithm 2). Lengths are in the normalised frame
    unless the name ends in ``_m``.

    The defaults are the ``default`` preset's (:func:`gpatlas.presets.get_preset`);
    :meth:`paper` gives the original's values.

    Parameters
    ----------
    kernel : str
        ``thin_plate`` (default), ``squared_exponential`` or ``matern52``.
    R : float
        Thin-plate support radius (ALGORITHM.md: 2.0).
    R_at_least_span : bool
        Use R = max(``R``, ``R_span_factor`` × the largest distance between the training
        points at ``fit``). The paper defines R as "the largest r in the training set"; the
        original regressor stored that distance but its kernel used R = 2 and solved the
        (strongly indefinite: eigenvalues near −100 measured) system with a robust LDLT
        (ALGORITHM.md §6). A Cholesky factorisation needs R at least the span; dense prior
        points and small noise can still fail at R = span.
    R_span_factor : float
        1.0 reproduces the original; MEASURED.md found 1.5 safe for every set tried (the
        default: free-space points make R = span indefinite, tests/gp/test_shape.py).
    length_scale, kernel_variance : float
        For the squared-exponential and Matérn kernels.
    prior_radius : float
        Radius of the outer sphere of +1 prior points (the original code: 2.0; the paper's
        pseudo-code says 1.1).
    prior_ring_z : tuple of float
        Heights of the prior rings on that sphere, as fractions of ``prior_radius``
        (the original: z = −4/3, 0, 4/3 at radius 2, i.e. −2/3, 0, 2/3).
    prior_azimuths : int
        Points per ring (the original: 5, so 15 prior points).
    prior_count : int or None
        If set, use this many nearly uniform points (golden-angle spiral) on the prior sphere
        instead of the rings: with only 15 points the mean dips below 0 between them and
        marching cubes finds spurious lobes far from the data.
    prior_label : float
        Target of the outer prior points (+1).
    centroid_prior : bool
        Add one point at the centroid with target ``centroid_label`` (paper: yes; the code
        that produced the tables: no).
    centroid_label : float
    noise_camera, noise_touch, noise_free, noise_prior : float
        Noise variance per observation source, relative to the covariance's amplitude (the
        covariance is ``a · (k + diag(noise))``; with ``hyperparameters="fixed"`` a = 1, so
        these are absolute variances as in the original). Defaults: 0.001 for camera and
        0.0005 for touch points, 0.05 for free-space and prior points (the original tables:
        0.05 for all; the original robot code: 0.01 camera, 0.005 touch, as absolute
        variances with a = 1). With ``hyperparameters="ml"`` the camera and touch values are
        the lower bounds (and start values) of their estimates, and decide them: the
        likelihood always prefers less noise (docs/design.md). Measured on 36 initial views of
        18 objects, 0.001 instead of 0.01 gives a smaller error on 29 of them and a median
        z_rms of 0.95 / 0.86 (built-in / scanned) instead of 1.57 / 1.22
        (``benchmarks/bench_calibration.py``).
    noise_camera_m, noise_touch_m : float or None
        A sensor's noise in metres (standard deviation along the surface normal: a depth
        camera's spec, a touch sensor's accuracy), instead of the ratios above. Each point of
        that source then gets its own noise in f, this distance times the model's gradient
        magnitude there (first order: a point displaced by δ along the normal changes f by
        ‖∇f‖ δ), and the noise is not estimated. Camera points get it after the fit
        (recomputed twice), contacts against the model they are added to; both are
        recomputed after every re-estimate of the hyperparameters (the likelihood sees the
        median of a source's ratios). Default None: the ratios.
    hyperparameters : str
        ``"fixed"`` (the original: amplitude 1, the noise and kernel scale as given) or
        ``"ml"``: type-II maximum likelihood (:mod:`gpatlas.gp.hyper`). The amplitude a takes
        its closed-form maximum after every fit and update (free); the kernel scale (R within
        [``R_span_factor``, ``R_max_span_factor``] × the span, or the length-scale within
        ``length_scale_bounds``) and the camera and touch noise ratios (within
        [``noise_*``, ``noise_ratio_max``]) are estimated at ``fit`` and again every
        ``hyper_every`` updates, warm-started, on at most ``hyper_max_points`` points.
    R_max_span_factor : float
        Upper bound of the estimated R, as a multiple of the span.
    length_scale_bounds : (2,) float
        Bounds of the estimated length-scale (SE, Matérn), normalised units.
    noise_ratio_max : float
        Upper bound of the estimated noise ratios (the camera's).
    noise_touch_max : float
        Upper bound of the estimated touch noise ratio: a touch is never taken as noisier
        than the camera at its best (``noise_camera``'s default). Without it the likelihood
        explains the touches that contradict the model — the ones a planner aims at, where
        the model is wrong — as noise: on the built-in container, after 8 pokes it estimated
        1.0 (the bound), the touches stopped counting and the error rose from 2.4 to
        12.5 mm (docs/BENCHMARKS.md, issue #12).
    hyper_every : int
        Re-estimate the kernel scale and noise ratios after this many updates.
    hyper_max_points : int
        The estimate uses every prior point and an evenly spaced subset of the others, at
        most this many points in all (each step costs O(n³)).
    hyper_max_iterations : int
        L-BFGS-B iterations per estimate.
    amplitude : str
        With ``hyperparameters="ml"``, where the amplitude comes from: ``"likelihood"`` (the
        closed-form maximum) or ``"touches"`` (the default): from each touch's contacts
        before they are added, r = a μ²/σ_f² (the amplitude that would have made their
        z = μ/σ standard normal, with the sensor's noise when ``noise_touch_m`` gives it,
        else none), averaged over the touches with the likelihood's amplitude counted as
        ``amplitude_prior_touches`` more. A prequential estimate (Dawid 1984): it asks how
        far from the prediction the next touch finds the surface, which the likelihood's
        does not (its amplitude falls as 1/n as dense slide rows arrive). Measured on both
        object sets and all four strategies after 50 touches, it puts the ground truth's
        calibration in the issue's range in all four scanned cells (the likelihood's: one);
        the touches' mean alone narrowed σ 16-fold after five random pokes and that run
        stopped falsely (docs/BENCHMARKS.md, issue #12, part 20).
    amplitude_min_touches : int
        Touches with contacts before ``amplitude="touches"`` takes over.
    amplitude_prior_touches : int
        With ``amplitude="touches"``, how many touches the likelihood's amplitude a_L counts
        as: after n touches with residuals r_t the amplitude is
        (n₀ a_L + Σ r_t) / (n₀ + n), the posterior mean of a conjugate prior centred on a_L,
        so that a few touches that land near the prediction cannot narrow σ many-fold
        (0: the touches' mean alone). The touches find the surface near the prediction more
        easily than the ground truth lies near it, so their mean alone is too low: with
        n₀ = 5 max-variance's coverage fell to 0.82–0.84; 50 was chosen on the campaigns.
    free_space_label : str
        How a free-space point is labelled: ``clearance`` (the distance the probe travelled
        from it until it stopped, in normalised units, capped at ``free_space_cap``) or
        ``fixed`` (``free_space_fixed_m``, the robot code's guess of 0.03 m), or ``matched``:
        the clearance times the model's own gradient magnitude at the point (at least
        ``normal_min_gradient``), a label in the units of f, which is flat near its surface
        (as a normal's magnitude is matched in :meth:`ShapeModel.add_normals`;
        ``benchmarks/bench_free_space.py`` compares them), or ``inequality`` (the default):
        no label at all, the observation f(x) > 0 added one point at a time as its Gaussian
        site (assumed-density filtering, :mod:`gpatlas.gp.outside`; the clearance is not
        used). Never the true distance to the surface, which a robot does not know. With
        ``ExplorerParams.inside_depth_m`` it made touches improve the model on both object
        sets (docs/BENCHMARKS.md, "Do touches make the model better?").
    free_space_fixed_m : float
    free_space_cap : float
        Largest free-space target (normalised).
    free_space_max_radius : float
        Free-space points farther than this from the frame origin (normalised) are ignored:
        they carry little information about the surface and, beyond the prior sphere, would
        stretch the thin-plate kernel past its support.
    merge_distance : float
        New points closer than this (normalised) to an existing training point are dropped
        (with a warning): duplicates add nothing and would make the factorisation fail.
    max_points : int
        Cap on training points handed to the exact factorisation, in [10, 15000] (OpenBLAS
        crashed at 16,000 on this machine). A larger initial cloud is voxel-downsampled with a
        warning.
    frame_scale_factor : float
        The normalised unit is this many times the first cloud's largest centroid distance.
        A partial view under-estimates the object's size; a factor above 1 keeps the unseen
        side of the object away from the prior sphere (default 1.3; the original: 1).
    far_warning_radius : float
        Warn when data land farther than this from the frame origin (normalised).
    normal_noise : float
        Standard deviation of a contact normal's components (a unit vector), relative to the
        gradient magnitude: about the sine of its angular error (0.1: ≈ 6°, a force sensor's
        order). Used by :meth:`ShapeModel.add_normals`.
    camera_normal_noise : float
        The same for the normals estimated from the camera cloud (``camera_normals``): larger,
        because a plane fitted to a dozen noisy neighbours also averages over curvature
        (0.5 gave the smallest error of 0.2 and 0.5 on initial views, issue #15).
    normal_min_gradient : float
        Smallest gradient magnitude (normalised units) a normal observation asks for where
        the model's own gradient is flatter still.
    camera_normals : int
        When ``fit`` is given the cloud's normals, this many of them (evenly spread over the
        cloud) become normal observations; 0: none.
    """

    kernel: str = param("thin_plate", Options(*KERNELS))
    R: float = param(2.0, POSITIVE)
    R_at_least_span: bool = param(True, Boolean())
    R_span_factor: float = param(1.5, POSITIVE)
    length_scale: float = param(0.5, POSITIVE)
    kernel_variance: float = param(1.0, POSITIVE)
    prior_radius: float = param(2.0, POSITIVE)
    prior_ring_z: tuple[float, ...] = param(_ORIGINAL_RING_Z, Sequence(Real(-1, 1)))
    prior_azimuths: int = param(5, Integer(low=0))
    prior_count: int | None = param(None, maybe(Integer(low=1)))
    prior_label: float = param(1.0, Real())
    centroid_prior: bool = param(False, Boolean())
    centroid_label: float = param(-1.0, Real())
    noise_camera: float = param(0.001, POSITIVE)
    noise_touch: float = param(0.0005, POSITIVE)
    noise_camera_m: float | None = param(None, maybe(POSITIVE))
    noise_touch_m: float | None = param(None, maybe(POSITIVE))
    noise_free: float = param(0.05, POSITIVE)
    noise_prior: float = param(0.05, POSITIVE)
    free_space_label: str = param("inequality", Options("clearance", "fixed", "matched",
                                                       "inequality"))
    free_space_fixed_m: float = param(0.03, POSITIVE)
    free_space_cap: float = param(0.2, POSITIVE)
    free_space_max_radius: float = param(1.5, POSITIVE)
    merge_distance: float = param(1e-4, NON_NEGATIVE)
    max_points: int = param(12000, Integer(_MIN_POINTS, _MAX_EXACT_POINTS))
    frame_scale_factor: float = param(1.3, POSITIVE)
    far_warning_radius: float = param(1.9, POSITIVE)
    hyperparameters: str = param("ml", Options("fixed", "ml"))
    R_max_span_factor: float = param(3.0, POSITIVE)
    length_scale_bounds: tuple[float, float] = param((0.05, 5.0), Sequence(POSITIVE, length=2))
    noise_ratio_max: float = param(1.0, POSITIVE)
    noise_touch_max: float = param(0.001, POSITIVE)
    hyper_every: int = param(10, Integer(low=1))
    hyper_max_points: int = param(1500, Integer(low=_MIN_POINTS))
    hyper_max_iterations: int = param(30, Integer(low=1))
    amplitude: str = param("touches", Options("likelihood", "touches"))
    amplitude_min_touches: int = param(1, Integer(low=1))
    amplitude_prior_touches: int = param(50, Integer(low=0))
    normal_noise: float = param(0.1, POSITIVE)
    camera_normal_noise: float = param(0.5, POSITIVE)
    normal_min_gradient: float = param(0.01, POSITIVE)
    camera_normals: int = param(0, Integer(low=0))

    _relations = (Ordered("R_span_factor", "R_max_span_factor"),
                  Rule(lambda p: p.length_scale_bounds[0] <= p.length_scale_bounds[1],
                       "length_scale_bounds must be (low, high), got {length_scale_bounds}"),
                  Rule(lambda p: max(p.noise_camera, p.noise_touch) <= p.noise_ratio_max,
                       "noise_camera and noise_touch must be <= noise_ratio_max "
                       "({noise_ratio_max})"),
                  Ordered("noise_touch", "noise_touch_max"))

    @classmethod
    def paper(cls) -> GPParams:
        """The original code's values (ALGORITHM.md §2), every one spelled out so that a change
        of the defaults never changes the ``paper`` preset."""
        return cls(kernel="thin_plate", R=2.0, R_at_least_span=True, R_span_factor=1.0,
                   length_scale=0.5, kernel_variance=1.0, prior_radius=2.0,
                   prior_ring_z=_ORIGINAL_RING_Z, prior_azimuths=5, prior_count=None,
                   prior_label=1.0, centroid_prior=False, centroid_label=-1.0,
                   noise_camera=0.05, noise_touch=0.05, noise_free=0.05, noise_prior=0.05,
                   noise_camera_m=None, noise_touch_m=None,
                   free_space_label="clearance", free_space_fixed_m=0.03, free_space_cap=0.2,
                   free_space_max_radius=1.5, merge_distance=1e-4, max_points=12000,
                   frame_scale_factor=1.0, far_warning_radius=1.9, hyperparameters="fixed",
                   R_max_span_factor=3.0, length_scale_bounds=(0.05, 5.0),
                   noise_ratio_max=1.0, noise_touch_max=0.05, hyper_every=5, hyper_max_points=1500,
                   hyper_max_iterations=30, normal_noise=0.1, camera_normal_noise=0.5,
                   normal_min_gradient=0.01, camera_normals=0, amplitude="likelihood",
                   amplitude_min_touches=1, amplitude_prior_touches=50)

    def make_kernel(self, span: float = 0.0, scale: float | None = None) -> Kernel:
        """The kernel; ``span`` is the largest distance between training points, ``scale``
        an estimated R or length-scale (with ``hyperparameters="ml"`` the amplitude is the
        GP's, so the kernel's own variance is 1)."""
        if self.kernel == "thin_plate":
            R = self.R if scale is None else scale
            R = max(R, self.R_span_factor * span) if self.R_at_least_span else R
            return make_kernel("thin_plate", R=R)
        if scale is None:
            return make_kernel(self.kernel, length_scale=self.length_scale,
                               variance=self.kernel_variance)
        return make_kernel(self.kernel, length_scale=scale, variance=1.0)

    def noise_for(self, source: str) -> float:
        """The noise ratio of a value source (normal observations carry their own)."""
        return float(getattr(self, f"noise_{source}"))


@dataclass(frozen=True)
class Frame:
    """Similarity transform between metres and the normalised frame: u = (x − centre) / scale.

    Parameters
    ----------
    centre : (3,) float, metres
    scale : float, metres per normalised unit
    """

    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "centre", as_points(self.centre, "Frame.centre")[0])
        positive(self.scale, "Frame.scale")

    @classmethod
    def from_points(cls, points: np.ndarray) -> Frame:
        """Centroid and largest centroid distance of ``points`` (Algorithm 4, line 2)."""
        centre = points.mean(axis=0)
        scale = float(np.max(np.linalg.norm(points - centre, axis=1)))
        if scale <= 1e-9:
            raise ValueError("points are all identical: cannot normalise a single location")
        return cls(centre, scale)

    def __eq__(self, other) -> bool:
        # The generated __eq__ would compare the centre arrays elementwise and raise.
        if not isinstance(other, Frame):
            return NotImplemented
        return bool(np.array_equal(self.centre, other.centre)) and self.scale == other.scale

    __hash__ = None  # mutable-array field: not hashable (as the generated class already was)

    def to_normalised(self, x: np.ndarray) -> np.ndarray:
        return (x - self.centre) / self.scale

    def to_metres(self, u: np.ndarray) -> np.ndarray:
        return u * self.scale + self.centre

    def to_dict(self) -> dict:
        return {"centre": self.centre.tolist(), "scale": self.scale}


def _span(points: np.ndarray) -> float:
    """Largest distance between two of ``points`` (it is attained on the convex hull)."""
    try:
        hull = points[ConvexHull(points).vertices]
    except (QhullError, ValueError):  # flat or tiny sets: use them all
        hull = points
    return float(pairwise_distances(hull, hull).max())


def prior_sphere_points(params: GPParams) -> np.ndarray:
    """The outer prior points (normalised frame): rings of azimuths on the prior sphere, or
    ``prior_count`` spiral points."""
    if params.prior_count is not None:
        return fibonacci_sphere(params.prior_count) * params.prior_radius
    pts = []
    for z_frac in params.prior_ring_z:
        ring_radius = np.sqrt(max(0.0, 1.0 - z_frac**2))
        for k in range(params.prior_azimuths):
            phi = 2.0 * np.pi * k / params.prior_azimuths
            pts.append([ring_radius * np.cos(phi), ring_radius * np.sin(phi), z_frac])
    return np.asarray(pts, dtype=float).reshape(-1, 3) * params.prior_radius


class ShapeModel:
    """GP implicit surface of one object, fed with clouds and touches (Algorithm 2).

    Parameters
    ----------
    params : GPParams, optional
        Default ``GPParams()``: the ``default`` preset's shape model.

    Attributes
    ----------
    frame_ : Frame
        The fixed normalisation (set by ``fit``, changed only by ``renormalise``).
    gp_ : ExactGP
        The GP in the normalised frame.
    sources_ : (n,) int
        Index into ``SOURCES`` for every training point of ``gp_``.
    """

    def __init__(self, params: GPParams | None = None):
        self.params = params

    @property
    def params_(self) -> GPParams:
        return self.params if self.params is not None else GPParams()

    # ---------------------------------------------------------------- fitting
    def fit(self, points, source: str = "camera", frame: Frame | None = None,
            normals=None) -> ShapeModel:
        """Fit to a surface cloud, fixing the normalised frame.

        Parameters
        ----------
        points : (n, 3) float, metres
            Surface points (n >= 3).
        source : str
            ``camera`` or ``touch``: selects the noise variance.
        frame : Frame, optional
            Use this frame instead of the cloud's centroid and radius.
        normals : (n, 3) float, optional
            Outward normals of ``points`` (e.g. :func:`gpatlas.perception.normals.
            estimate_normals`); ``GPParams.camera_normals`` of them, evenly spread, are added
            with :meth:`add_normals` after the fit (the hyperparameters are estimated from
            the points alone).

        Returns
        -------
        self
        """
        pts = as_points(points, "points", min_points=3)
        if normals is not None:
            normals = as_points(normals, "normals")
            if normals.shape != pts.shape:
                raise ValueError(f"normals {normals.shape} must have the shape of points "
                                 f"{pts.shape}")
        picked = spread_indices(len(pts), self.params_.camera_normals) if normals is not None \
            else None
        given = pts
        self._check_source(source, surface=True)
        p = self.params_
        if pts.shape[0] > p.max_points - self._n_priors(p):
            pts = self._downsample_to(pts, p.max_points - self._n_priors(p))
        if frame is None:
            frame = Frame.from_points(pts)
            frame = Frame(frame.centre, frame.scale * p.frame_scale_factor)
        self.frame_ = frame
        surface = self._drop_duplicates(self.frame_.to_normalised(pts), None)
        if surface.shape[0] < 3:
            raise ValueError(f"points has fewer than 3 distinct points "
                             f"({surface.shape[0]} after merging duplicates)")
        priors = prior_sphere_points(p)
        X = [surface, priors]
        y = [np.zeros(len(surface)), np.full(len(priors), p.prior_label)]
        codes = [np.full(len(surface), _SOURCE_CODE[source]),
                 np.full(len(priors), _SOURCE_CODE["prior"])]
        if p.centroid_prior:
            X.append(np.zeros((1, 3)))
            y.append(np.array([p.centroid_label]))
            codes.append(np.array([_SOURCE_CODE["prior"]]))
        X = np.concatenate(X)
        codes = np.concatenate(codes)
        # normal and inside rows carry their own noise
        self._ratios = {i: p.noise_for(name) for i, name in enumerate(SOURCES)
                        if name not in ("normal", "inside")}
        self._scale = None
        self._updates = 0
        self._touch_residuals = []  # a μ²/σ_f² of each touch before it (``amplitude``)
        self.hyperparameters_ = {"mode": p.hyperparameters, "estimates": 0}
        y = np.concatenate(y)
        kernel = p.make_kernel(_span(X))
        self.sources_ = codes.astype(np.int8)
        self._row_noise = np.full(len(X), np.nan)  # normals' and noise-in-metres rows' own
        # With "ml" the estimate refits the GP: factorise with the start values only if it
        # fails (the factorisation is the fit's O(N³)).
        if p.hyperparameters != "ml" or not self._estimate_hyperparameters((X, y, kernel)):
            self.gp_ = ExactGP(kernel).fit(X, y, self._noise_all())
        self._update_amplitude()
        self._apply_metres_noise(passes=_METRES_NOISE_PASSES)
        self._warn_if_far(surface)
        if picked is not None and len(picked):
            self._add_normals(given[picked], normals[picked], self.params_.camera_normal_noise,
                              as_update=False)
        return self

    def add_surface(self, points, source: str = "touch") -> int:
        """Append surface points (target 0). Returns how many were added (after merging)."""
        self._check_fitted()
        self._check_source(source, surface=True)
        pts = as_points(points, "points")
        u = self._drop_duplicates(self.frame_.to_normalised(pts), self.gp_.X_)
        row_noise = None if self._noise_m(source) is None else self._metres_ratios(u, source)
        if source == "touch" and len(u) and self.params_.amplitude == "touches":
            self._record_touch_residual(u, row_noise)
        return self._append(u, np.zeros(len(u)), source, row_noise=row_noise)

    def _record_touch_residual(self, u: np.ndarray, row_noise: np.ndarray | None) -> None:
        """Remember a μ² / (σ_f² + a ρ) over a touch's contacts ``u`` (normalised) before
        they are added: a divided by their z_rms², amplitude-free (``amplitude="touches"``).
        """
        a = self.gp_.amplitude_
        mean, var = self.gp_.predict(u)
        var = var + (0.0 if row_noise is None else a * row_noise)
        keep = var > 0
        if np.any(keep):
            self._touch_residuals.append(float(np.mean(a * mean[keep] ** 2 / var[keep])))

    def add_free_space(self, points, clearance) -> int:
        """Append free-space points the probe passed through.

        Parameters
        ----------
        points : (k, 3) float, metres
        clearance : (k,) float, metres
            Distance travelled by the probe from each point until it stopped.

        Returns
        -------
        int : how many were added.
        """
        self._check_fitted()
        pts = as_points(points, "points")
        clearance = np.asarray(clearance, dtype=float).reshape(-1)
        if clearance.shape[0] != pts.shape[0] or not np.all(np.isfinite(clearance)) \
                or np.any(clearance < 0):
            raise ValueError(f"clearance must be {pts.shape[0]} finite values >= 0")
        p = self.params_
        if p.free_space_label == "inequality":
            return self._add_sites(pts, "free")
        if p.free_space_label == "fixed":
            labels = np.full(len(pts), p.free_space_fixed_m / self.frame_.scale)
        else:
            labels = clearance / self.frame_.scale
        labels = np.minimum(labels, p.free_space_cap)
        u = self.frame_.to_normalised(pts)
        if p.free_space_label == "matched":
            labels = labels * np.maximum(np.linalg.norm(self.gp_.gradient(u), axis=1),
                                         p.normal_min_gradient)
        keep = self._not_duplicate_mask(u, self.gp_.X_)
        keep &= np.linalg.norm(u, axis=1) <= p.free_space_max_radius
        return self._append(u[keep], labels[keep], "free")

    def add_inside(self, points) -> int:
        """Append points known to lie inside the object, as the inequality f(x) < 0 (its
        Gaussian site, :mod:`gpatlas.gp.outside`): e.g. just behind a contact along the
        probe's approach, where the probe was stopped by material.

        Parameters
        ----------
        points : (k, 3) float, metres

        Returns
        -------
        int : how many were added (a point the model already puts well inside adds nothing).
        """
        self._check_fitted()
        return self._add_sites(as_points(points, "points"), "inside")

    def _add_sites(self, points, source: str) -> int:
        """The inequality f(x) > 0 (``"free"``) or f(x) < 0 (``"inside"``) at ``points``:
        each point's Gaussian site against the model as the points before it left it
        (sequential, so that two points of one path do not count the same evidence twice),
        as a row with its own noise. One model update."""
        p = self.params_
        sign = 1.0 if source == "free" else -1.0  # f < 0 is −f > 0
        u = self.frame_.to_normalised(points)
        u = u[np.linalg.norm(u, axis=1) <= p.free_space_max_radius]
        added = 0
        for x in u:
            if not self._not_duplicate_mask(x[None], self.gp_.X_)[0]:
                continue
            mean, var = self.gp_.predict(x[None])
            if not var[0] > 0:
                continue
            site_mean, site_var = outside_site(sign * mean, var)
            if np.isfinite(site_var[0]):
                self._append(x[None], sign * site_mean, source,
                             row_noise=site_var / self.gp_.amplitude_, as_update=False)
                added += 1
        # one model update, as the other labellings (re-estimation schedule; a re-estimate
        # updates the amplitude itself, and each append already did)
        if added:
            self._count_update()
        return added

    def add_normals(self, points, normals, noise: float | None = None) -> int:
        """Append measured outward surface normals (a force sensor's contact normal, a
        simulated probe's mesh normal) as derivative observations (issue #15).

        A normal n at x says that ∇f(x) points along n; its length is not measured. Each
        normal becomes three rows ∂f/∂u_k (x) = g n_k, where g is the model's own gradient
        magnitude at x before the observation (at least ``GPParams.normal_min_gradient``):
        the observation turns the predicted surface without asking the implicit function for
        a steepness the rest of the data do not support. The noise is
        ``GPParams.normal_noise`` × g per component.

        Parameters
        ----------
        points : (k, 3) float, metres
            Where the normals were measured (add them with :meth:`add_surface` too).
        normals : (k, 3) float
            Outward normals; any positive length (made unit).
        noise : float, optional
            Their noise (as ``GPParams.normal_noise``, the default).

        Returns
        -------
        int : how many normals were added (each is three training rows).
        """
        return self._add_normals(points, normals, noise, as_update=True)

    def _add_normals(self, points, normals, noise, as_update: bool) -> int:
        """``add_normals``; with ``as_update=False`` (camera normals, part of ``fit``) the
        re-estimation schedule does not count it."""
        self._check_fitted()
        pts = as_points(points, "points")
        nrm = as_points(normals, "normals")
        if nrm.shape != pts.shape:
            raise ValueError(f"normals {nrm.shape} must have the shape of points {pts.shape}")
        nrm, norms = unit_rows(nrm)
        if np.any(norms < 1e-12):
            bad = int(np.argmin(norms))
            raise ValueError(f"normals[{bad}] = {normals[bad]!r} has no direction")
        if len(pts) == 0:
            return 0
        p = self.params_
        u = self.frame_.to_normalised(pts)
        g = np.maximum(np.linalg.norm(self.gp_.gradient(u), axis=1), p.normal_min_gradient)
        g3 = np.repeat(g, 3)
        # Noise ratios are relative to the amplitude (the covariance is a (k + Σ)); this one
        # is fixed now, with the amplitude of the moment (re-estimates leave it).
        sigma = p.normal_noise if noise is None else positive(noise, "noise")
        ratio = (sigma * g3) ** 2 / self.gp_.amplitude_
        self._append(np.repeat(u, 3, axis=0), (g[:, None] * nrm).reshape(-1), "normal",
                     np.tile(np.eye(3), (len(u), 1)), ratio, as_update)
        return len(u)

    def _append(self, u: np.ndarray, y: np.ndarray, source: str,
                directions: np.ndarray | None = None, row_noise: np.ndarray | None = None,
                as_update: bool = True) -> int:
        if len(u) == 0:
            return 0
        p = self.params_
        if self.gp_.n_ + len(u) > p.max_points:
            raise ValueError(f"adding {len(u)} points would exceed GPParams.max_points = "
                             f"{p.max_points} (exact GP); downsample the data first")
        codes = np.full(len(u), _SOURCE_CODE[source], dtype=np.int8)
        row_noise = np.full(len(u), np.nan) if row_noise is None else row_noise
        noise = np.where(np.isnan(row_noise), self._ratios.get(int(codes[0]), 0.0), row_noise)
        try:
            self.gp_.update(u, y, noise, directions=directions)
        except NotPositiveDefiniteError:
            # New points stretched the data beyond the kernel's support (thin-plate, r > R):
            # refit everything with R recomputed from the enlarged span.
            warnings.warn("incremental update not positive definite: refitting the GP with "
                          "a kernel support covering all points", NumericalWarning,
                          stacklevel=3)
            X = np.vstack([self.gp_.X_, u])
            y_all = np.concatenate([self.gp_.y_, y])
            E = np.vstack([self.gp_.directions_,
                           np.zeros((len(u), 3)) if directions is None else directions])
            self.gp_ = ExactGP(p.make_kernel(_span(X), self._scale)).fit(
                X, y_all, np.concatenate([self._noise_all(), noise]), directions=E)
        self.sources_ = np.concatenate([self.sources_, codes])
        self._row_noise = np.concatenate([self._row_noise, row_noise])
        if as_update:
            self._count_update()
        self._update_amplitude()
        self._warn_if_far(u)
        return len(u)

    def _count_update(self) -> bool:
        """Count one model update; every ``hyper_every``-th re-estimates the hyperparameters
        (``"ml"``). Returns whether it did."""
        p = self.params_
        self._updates += 1
        if p.hyperparameters == "ml" and self._updates % p.hyper_every == 0:
            self._estimate_hyperparameters()
            return True
        return False

    # ------------------------------------------------------- hyperparameters
    def _noise_all(self, ratios: dict | None = None) -> np.ndarray:
        """The noise ratio of every training row: its source's, or its own (normals)."""
        ratios = self._ratios if ratios is None else ratios
        by_source = np.array([ratios.get(int(c), np.nan) for c in self.sources_])
        return np.where(np.isnan(self._row_noise), by_source, self._row_noise)

    def _update_amplitude(self) -> None:
        """The closed-form maximum-likelihood amplitude (``"ml"``), the touches' (``"ml"``
        with ``amplitude="touches"`` after ``amplitude_min_touches`` touches, shrunk toward
        the likelihood's by ``amplitude_prior_touches``) or 1 (``"fixed"``)."""
        p = self.params_
        touches = self._touch_residuals
        if p.hyperparameters != "ml":
            self._set_amplitude(1.0, "fixed")
            return
        likelihood = self.gp_.ml_amplitude()
        n, n0 = len(touches), p.amplitude_prior_touches
        shrunk = (n0 * likelihood + sum(touches)) / (n0 + n) if n0 + n else 0.0
        if p.amplitude == "touches" and n >= p.amplitude_min_touches and shrunk > 0:
            self._set_amplitude(float(shrunk), "touches")
        else:
            self._set_amplitude(likelihood, "likelihood")

    def _set_amplitude(self, amplitude: float, source: str) -> None:
        self.gp_.set_amplitude(amplitude)
        self.hyperparameters_.update(amplitude=amplitude, amplitude_source=source)

    def _estimation_subset(self) -> np.ndarray:
        """Every prior and free-space point and evenly spaced surface points, at most
        ``hyper_max_points`` in all (deterministic: a resumed run estimates the same). Normal
        observations are left out: the estimate is of the value observations' model."""
        surface = np.flatnonzero(self._surface_mask())
        rest = np.flatnonzero(~self._surface_mask()
                              & (self.sources_ != _SOURCE_CODE["normal"]))
        room = max(self.params_.hyper_max_points - len(rest), 3)
        if len(surface) > room:
            surface = surface[spread_indices(len(surface), room)]
        return np.sort(np.concatenate([surface, rest]))

    def _estimate_hyperparameters(self, data=None) -> bool:
        """Maximise the marginal likelihood over the kernel scale and the camera and touch
        noise ratios (warm-started from the current values), then refit the GP with them;
        on failure keep the current values with a ``NumericalWarning`` and return False.

        ``data`` = (X, y, kernel) of a GP not yet factorised (``fit``), else ``gp_``'s.
        """
        p = self.params_
        X, y, kernel = (self.gp_.X_, self.gp_.y_, self.gp_.kernel_) if data is None else data
        E = self.gp_.directions_ if data is None else None
        pick = self._estimation_subset()
        codes = self.sources_[pick]
        learn = tuple(_SOURCE_CODE[name] for name in ("camera", "touch")
                      if np.any(codes == _SOURCE_CODE[name]) and self._noise_m(name) is None)
        # One noise per source in the likelihood: inequality sites (free or inside), whose
        # rows carry their own noise, enter it with the free-space source's ratio, and a
        # source with its noise in metres with the median of its rows'.
        free = self._ratios[_SOURCE_CODE["free"]]
        present = {int(c): self._likelihood_ratio(int(c), free) for c in np.unique(codes)}
        likelihood = MarginalLikelihood(X[pick], y[pick], codes, p.kernel, present, learn)
        span = _span(X)  # the bounds of R and the refit's kernel
        if p.kernel == "thin_plate":
            bounds = (p.R_span_factor * span, p.R_max_span_factor * span)
            start = kernel.R
        else:
            bounds, start = tuple(p.length_scale_bounds), kernel.length_scale
        fit = fit_hyperparameters(
            likelihood, float(np.clip(start, *bounds)), bounds,
            {c: (p.noise_for(SOURCES[c]),
                 p.noise_touch_max if SOURCES[c] == "touch" else p.noise_ratio_max)
             for c in learn},
            max_iterations=p.hyper_max_iterations)
        self.hyperparameters_.update(status=fit.status, log_likelihood=fit.log_likelihood,
                                     estimates=self.hyperparameters_["estimates"] + 1)
        if fit.status == "failed":
            warnings.warn(f"hyperparameter estimate failed ({fit.message}); keeping the "
                          "previous values", NumericalWarning, stacklevel=3)
            return False
        ratios = {**self._ratios, **{c: fit.ratios[c] for c in learn}}
        try:
            refit = ExactGP(p.make_kernel(span, fit.scale)).fit(
                X, y, self._noise_all(ratios), directions=E)
        except NotPositiveDefiniteError as err:
            warnings.warn(f"refit with the estimated hyperparameters failed ({err}); keeping "
                          "the previous values", NumericalWarning, stacklevel=3)
            return False
        self.gp_, self._ratios, self._scale = refit, ratios, fit.scale
        self.hyperparameters_.update(scale=fit.scale, noise_camera=ratios[0],
                                     noise_touch=ratios[1])
        if data is None:  # fit() converts after its own amplitude update
            self._update_amplitude()
            self._apply_metres_noise(passes=1)
        return True

    def _noise_m(self, source: str) -> float | None:
        """The noise of a surface source in metres, or None (its ratio applies)."""
        return getattr(self.params_, f"noise_{source}_m", None)

    def _metres_ratios(self, u: np.ndarray, source: str) -> np.ndarray:
        """Noise ratios of the points ``u`` (normalised) whose noise is ``noise_<source>_m``
        along the normal: (σ_m / scale · ‖∇μ‖)² / a."""
        g = np.maximum(np.linalg.norm(self.gp_.gradient(u), axis=1), _MIN_NOISE_GRADIENT)
        return (self._noise_m(source) / self.frame_.scale * g) ** 2 / self.gp_.amplitude_

    def _apply_metres_noise(self, passes: int) -> None:
        """Give every point of a source with its noise in metres its ratio against the
        current model and refit with them, ``passes`` times (each refit changes ∇μ)."""
        metres = [c for c in (_SOURCE_CODE["camera"], _SOURCE_CODE["touch"])
                  if self._noise_m(SOURCES[c]) is not None and np.any(self.sources_ == c)]
        if not metres:
            return
        for _ in range(passes):
            before = self._row_noise.copy()
            for c in metres:
                rows = self.sources_ == c
                self._row_noise[rows] = self._metres_ratios(self.gp_.X_[rows], SOURCES[c])
            try:
                self.gp_ = ExactGP(self.gp_.kernel_).fit(self.gp_.X_, self.gp_.y_,
                                                         self._noise_all(),
                                                         directions=self.gp_.directions_)
            except NotPositiveDefiniteError as err:
                self._row_noise = before
                warnings.warn(f"refit with the noise in metres failed ({err}); keeping the "
                              "previous noise", NumericalWarning, stacklevel=3)
                return
            self._update_amplitude()

    def _likelihood_ratio(self, code: int, default: float) -> float:
        """The one noise ratio of source ``code`` in the likelihood (see the caller)."""
        if self._noise_m(SOURCES[code]) is not None:
            own = self._row_noise[self.sources_ == code]
            if np.any(np.isfinite(own)):
                return float(np.nanmedian(own))
        return self._ratios.get(code, default)

    def renormalise(self) -> ShapeModel:
        """Recompute the frame from all surface points and refit from scratch (explicit, rare).

        Free-space targets and normal observations are rescaled with the frame (inequality
        sites, free or inside, are made again against the refitted model); prior points are
        regenerated.
        """
        self._check_fitted()
        surface = self.surface_points_
        codes = self.sources_[self._surface_mask()]
        new = ShapeModel(self.params_)
        first = codes == codes[0]
        new.fit(surface[first], SOURCES[codes[0]], frame=Frame.from_points(surface))
        rest = ~first
        for code in np.unique(codes[rest]):
            new.add_surface(surface[rest & (codes == code)], SOURCES[code])
        free = self.sources_ == _SOURCE_CODE["free"]
        if np.any(free):
            pts = self.frame_.to_metres(self.gp_.X_[free])
            new.add_free_space(pts, self.gp_.y_[free] * self.frame_.scale)
        inside = self.sources_ == _SOURCE_CODE["inside"]
        if np.any(inside):
            new.add_inside(self.frame_.to_metres(self.gp_.X_[inside]))
        normal = self.sources_ == _SOURCE_CODE["normal"]
        if np.any(normal):
            # ∇ in the new frame is (new scale / old scale) × ∇ in the old one.
            u = new.frame_.to_normalised(self.frame_.to_metres(self.gp_.X_[normal]))
            ratio = new.frame_.scale / self.frame_.scale
            new._append(u, self.gp_.y_[normal] * ratio, "normal",
                        self.gp_.directions_[normal], self._row_noise[normal] * ratio**2)
        self.frame_, self.gp_, self.sources_ = new.frame_, new.gp_, new.sources_
        self._row_noise = new._row_noise
        self._update_amplitude()  # the touches' record is this model's, not the refit's
        return self

    # ---------------------------------------------------------------- queries
    def value(self, points) -> np.ndarray:
        """GP mean f at ``points`` (n, 3) metres: < 0 inside, 0 on the surface, > 0 outside."""
        self._check_fitted()
        return self.gp_.predict(self._to_u(points), return_variance=False)

    def value_and_variance(self, points) -> tuple[np.ndarray, np.ndarray]:
        """GP mean and variance at ``points`` (n, 3) metres."""
        self._check_fitted()
        return self.gp_.predict(self._to_u(points))

    def variance(self, points) -> np.ndarray:
        return self.value_and_variance(points)[1]

    def standardised_surface_value(self, points, source: str = "touch") -> np.ndarray:
        """μ / σ of a surface observation (f = 0) at ``points`` in the model's predictive
        distribution, σ² = the variance of f plus the noise of ``source`` (its ratio, or its
        noise in metres at the point's gradient, as a new point of it would get): how many
        standard deviations the model puts the observed surface from where it predicted it
        (> 0: the point lay outside the predicted object). For an observation the model has
        not seen yet, a calibrated model makes this standard normal — a check of the
        uncertainty a robot can run without ground truth.

        Parameters
        ----------
        points : (n, 3) float, metres
        source : str
            ``camera`` or ``touch``.

        Returns
        -------
        (n,) float
        """
        self._check_source(source, surface=True)
        mean, var = self.value_and_variance(points)
        ratio = self._ratios[_SOURCE_CODE[source]] if self._noise_m(source) is None \
            else self._metres_ratios(self._to_u(points), source)
        return mean / np.sqrt(var + self.gp_.amplitude_ * ratio)

    def gradient(self, points) -> np.ndarray:
        """∇f at ``points`` (n, 3) metres, per metre, (n, 3)."""
        self._check_fitted()
        return self.gp_.gradient(self._to_u(points)) / self.frame_.scale

    def normal(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Outward unit normals ∇f/‖∇f‖ (n, 3) and ‖∇f‖ (per metre). Rows with ‖∇f‖ = 0
        are returned as zeros: callers treat a tiny norm as a degenerate normal."""
        g = self.gradient(points)
        n, norms = unit_rows(g)
        n[norms < 1e-300] = 0.0
        return n, norms

    # ------------------------------------------------------------- accessors
    def _surface_mask(self) -> np.ndarray:
        return (self.sources_ == _SOURCE_CODE["camera"]) | (self.sources_ == _SOURCE_CODE["touch"])

    @property
    def surface_points_(self) -> np.ndarray:
        """All surface training points (camera and touch), metres."""
        self._check_fitted()
        return self.frame_.to_metres(self.gp_.X_[self._surface_mask()])

    @property
    def n_points_(self) -> int:
        return self.gp_.n_

    @property
    def prior_variance_(self) -> float:
        """The variance of f before any data, a·k(x, x): no posterior variance exceeds it."""
        self._check_fitted()
        return self.gp_.prior_variance_

    def counts_(self) -> dict:
        return {name: int(np.sum(self.sources_ == i)) for i, name in enumerate(SOURCES)}

    # ---------------------------------------------------------------- helpers
    def _to_u(self, points) -> np.ndarray:
        return self.frame_.to_normalised(as_points(points, "points"))

    def _check_fitted(self):
        if not hasattr(self, "gp_"):
            raise RuntimeError("ShapeModel is not fitted yet: call fit() with a cloud first")

    @staticmethod
    def _check_source(source: str, surface: bool):
        allowed = ("camera", "touch") if surface else SOURCES
        if source not in allowed:
            raise ValueError(f"source must be one of {allowed}, got {source!r}")

    @staticmethod
    def _n_priors(p: GPParams) -> int:
        return len(prior_sphere_points(p)) + int(p.centroid_prior)

    def _not_duplicate_mask(self, u: np.ndarray, existing: np.ndarray | None) -> np.ndarray:
        tol = self.params_.merge_distance
        keep = np.ones(len(u), dtype=bool)
        if tol == 0 or len(u) == 0:
            return keep
        if existing is not None and len(existing):
            d, _ = cKDTree(existing).query(u, distance_upper_bound=tol)
            keep &= ~np.isfinite(d)
        # Within the batch: keep the first point of every close pair.
        for i, j in sorted(cKDTree(u).query_pairs(tol)):
            if keep[i]:
                keep[j] = False
        return keep

    def _drop_duplicates(self, u: np.ndarray, existing: np.ndarray | None) -> np.ndarray:
        keep = self._not_duplicate_mask(u, existing)
        dropped = int(np.sum(~keep))
        if dropped:
            warnings.warn(f"merged {dropped} duplicate point(s) closer than "
                          f"{self.params_.merge_distance:g} (normalised) to another point",
                          NumericalWarning, stacklevel=3)
        return u[keep]

    def _downsample_to(self, pts: np.ndarray, limit: int) -> np.ndarray:
        out, voxel = voxel_downsample_to(pts, limit)
        warnings.warn(f"cloud of {len(pts)} points exceeds the exact-GP cap "
                      f"({limit}); voxel-downsampled to {len(out)} points "
                      f"(voxel {voxel:.4g})", NumericalWarning, stacklevel=3)
        return out

    def _warn_if_far(self, u: np.ndarray) -> None:
        if len(u) == 0:
            return
        r = float(np.max(np.linalg.norm(u, axis=1)))
        if r > self.params_.far_warning_radius:
            warnings.warn(f"data at {r:.2f} normalised units from the frame origin, near or "
                          f"beyond the prior sphere ({self.params_.prior_radius}); call "
                          f"renormalise()", NumericalWarning, stacklevel=3)
