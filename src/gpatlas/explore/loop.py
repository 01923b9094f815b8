"""The exploration loop (paper Algorithm 4): model → plan → touch → update, until known.

Robots drive it step by step (``docs/robot.md``)::

    explorer = Explorer(strategy, rng=seed).start(cloud, log="run/session.sqlite")
    while (action := explorer.propose()) is not None:
        explorer.observe(robot.execute(action))

``run(probe)`` is exactly that loop. The explorer sees observations only, never the object.

``observe`` is a transaction: the observation is validated first (finite; every contact
within ``ExplorerParams.max_reach`` of the model's frame; room under ``GPParams.max_points``),
then committed to the session log, then the model is updated. A refused observation — or one
whose model update fails — changes neither the model nor the accepted log (it is kept in the
log's ``refused`` table), ``observe`` raises :class:`RefusedObservation` naming the problem,
and the session goes on: the action stays pending, to be observed again or re-proposed.
``Explorer.resume(path)`` rebuilds the model from the log by re-applying the accepted
observations with the same update code, restores the random generator and the counters, and
continues exactly where the run stopped (see ``gpatlas.explore.session``).
"""

from __future__ import annotations

import threading
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

import gpatlas
from gpatlas._params import (
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    Boolean,
    Integer,
    Ordered,
    Params,
    maybe,
    param,
)
from gpatlas._validate import NumericalWarning, as_points, positive
from gpatlas.actions import (
    Observation,
    Poke,
    Slide,
    action_from_dict,
    approach_directions,
    prediction_error_m,
)
from gpatlas.atlas.goal import Goal
from gpatlas.atlas.params import VARIANCE_TARGET, AtlasParams
from gpatlas.explore.session import LogEntry, SessionLog, differences, refuse_resume
from gpatlas.explore.strategies import Proposal
from gpatlas.explore.verify import grazing_poke, verification_error_m, verification_surface
from gpatlas.geometry import fibonacci_sphere, spread_indices
from gpatlas.gp.band import Z95, band_check
from gpatlas.gp.shape import GPParams, ShapeModel
from gpatlas.perception.normals import estimate_normals

__all__ = ["ExplorationResult", "Explorer", "ExplorerParams", "RefusedObservation",
           "StopCriteria", "TimeoutProbe", "TouchRecord"]

#: Gradient norm (per metre) below which the first-order depth estimate f / |∇f| is floored.
_MIN_GRADIENT_PER_M = 1e-9
#: Fewest surface points the shape model is fitted from (``ShapeModel.fit``).
_MIN_FIT_POINTS = 3
#: ``plan_status`` of a verification touch (``StopCriteria.verify_touches``).
VERIFY = "verify"


@dataclass(frozen=True)
class StopCriteria(Params):
    """When exploration stops (Algorithm 4, line 5, plus the robot's safety rules).

    Parameters
    ----------
    tolerance_m : float or None
        A goal in metres: stop when the whole 95 % band lies within it of the predicted
        surface (:mod:`gpatlas.atlas.goal`; issue #12's definition of "converged"), checked
        whenever the strategy finds every point of the predicted surface within it (1.96 σ_s
        ≤ τ) and every ``band_every`` touches. Default 5 mm (the default preset's goal;
        measured, it rarely stops within 100 touches: the run then ends at ``max_touches``,
        not converged, with the band's reach in ``band_max_m``). None (the ``paper``
        preset): the goal is ``variance_target``.
    band_every : int
        With a tolerance, check the band before every ``band_every``-th proposal (after 0,
        k, 2k, … touches) even while the strategy still finds points of the predicted surface
        above the tolerance: first-order σ_s overstates how far the surface can move where
        ‖∇μ‖ is small, so the band can be within τ while the planner still has targets
        (docs/BENCHMARKS.md, "band stop"). A check costs about one plan on a large model.
        0: only when the strategy finds nothing.
    verify_touches : int
        With a tolerance, when the band lies within it, first make this many verification
        touches (:mod:`gpatlas.explore.verify`): pokes along lines tangent to the predicted
        surface at the tolerance's distance outside it, one at a time, each drawn from the
        model as it is then. The run stops as converged only when every one meets nothing
        farther than the tolerance from the predicted surface; the first that does ends the
        round (its contact is added like any touch's) and planning goes on. 0: stop at once.
        16 by default: of the counts measured (8, 16), the one that kept 90 % of the stops
        honest both with exact camera views and with a depth error correlated between pixels
        (8 did only with exact views; docs/BENCHMARKS.md, parts 26 and 27).
    verify_far_fraction : float in [0, 1]
        The lines start from this share of the predicted surface farthest from the surface
        data (camera and touch points); 1: from anywhere on it, 0: from its farthest point.
    verify_free_space : bool
        Whether a verification touch's travelled path adds free-space points (with
        ``ExplorerParams.use_free_space``) as any touch's does; its contacts are added
        either way. False: a line that passes leaves the model as it was, so the model
        that stops is the one the lines verified — measured no better (88.6 % of the stops
        honest with exact views, 90.2 % with a correlated camera error, against 90.7 %
        each; docs/BENCHMARKS.md, part 28).
    variance_target : float
        V_max, the original's goal: stop when the strategy finds no point of the predicted
        surface above it (variance relative to the GP's amplitude). Used when ``tolerance_m``
        is None.
    max_touches : int
        Touch budget (tactile actions executed).
    max_consecutive_failures : int
        Stop after this many touches in a row without contact (regions the probe cannot
        reach, e.g. occluded by a grasping hand; probe errors and infeasible actions count
        too; verification touches, meant to meet nothing, do not). 0: never stop for this
        reason.
    schedule_start : float or None
        The original's variance-target schedule: start at this target and lower it by
        ``schedule_step`` each time the strategy finds nothing, down to ``variance_target``.
        None: use ``variance_target`` from the start.
    schedule_step : float
    """

    tolerance_m: float | None = param(0.005, maybe(POSITIVE))
    band_every: int = param(5, Integer(low=0))
    verify_touches: int = param(16, Integer(low=0))
    verify_far_fraction: float = param(1.0, FRACTION)
    verify_free_space: bool = param(True, Boolean())
    variance_target: float = param(0.1, VARIANCE_TARGET)
    max_touches: int = param(100, Integer(low=0))
    max_consecutive_failures: int = param(8, Integer(low=0))
    schedule_start: float | None = param(None, maybe(POSITIVE))
    schedule_step: float = param(0.1, POSITIVE)

    def goal(self, variance_target: float | None = None) -> Goal:
        """The goal: the tolerance, or else ``variance_target`` (default: the final V_max)."""
        v = self.variance_target if variance_target is None else variance_target
        return Goal(variance_target=v, tolerance_m=self.tolerance_m)

    def targets(self) -> list[float]:
        """The sequence of variance targets, ending with ``variance_target``."""
        if self.schedule_start is None or self.schedule_start <= self.variance_target:
            return [self.variance_target]
        n = int(np.ceil((self.schedule_start - self.variance_target) / self.schedule_step
                        - 1e-9))
        steps = [self.schedule_start - k * self.schedule_step for k in range(n)]
        return [t for t in steps if t > self.variance_target] + [self.variance_target]


@dataclass(frozen=True)
class ExplorerParams(Params):
    """How observations are turned into training data.

    Parameters
    ----------
    use_free_space : bool
        Add free-space points from the probe's travelled path (before a contact, or the whole
        path without one), labelled from the distance the probe travelled on from each (never
        the true distance): only where the model allows the surface there or puts the
        inside, so a phantom surface the probe passed through disappears.
    free_space_per_touch : int
        At most this many free-space points per touch, spread along the path (0 = all).
    inside_depth_m : float
        If > 0, the point this far behind each contact along the probe's approach
        (:func:`gpatlas.actions.approach_directions`) is added as inside the object, the
        inequality f < 0 (:meth:`gpatlas.gp.shape.ShapeModel.add_inside`): the probe was
        stopped by material there. Keep it below the thinnest wall. Default 1 mm (with
        the inequality free space, docs/BENCHMARKS.md); 0 (the paper preset): off.
    inside_per_touch : int
        At most this many such points per touch, spread along its contacts.
    use_normals : bool
        Add the contact normals a probe reports (``Observation.contact_normals``: a force
        sensor's, or a simulated probe's mesh normal) as derivative observations
        (:meth:`gpatlas.gp.shape.ShapeModel.add_normals`, issue #15).
    normals_per_touch : int
        At most this many normals per touch, spread along its contacts (a slide has many;
        each normal is three training rows).
    naive_probe_directions : int
        With no initial cloud, poke towards the workspace centre from this many directions
        (Algorithm 4, line 3).
    min_initial_contacts : int
        Contacts needed before the model can be fitted from naive probes (at least 3).
    renormalise_radius : float
        If a contact lands farther than this from the frame origin (normalised units), call
        ``ShapeModel.renormalise`` (explicit and logged in the touch record).
    planner_retries : int
        When the strategy fails to plan (status ``failed`` or ``budget``: e.g. no projection
        onto the predicted surface converged), plan again this many times (each attempt draws
        new random numbers) before stopping with ``stop_reason = "planner_<status>"``.
    max_reach : float
        ``observe`` refuses a contact farther than this from the model's frame origin, in
        normalised units (multiples of the frame's scale, 1.3 × the initial cloud's radius in
        the default preset; before the model is fitted, multiples of the naive probes'
        ``workspace_radius`` around ``workspace_center``). A touch lands on the object, so a
        contact far beyond it is a kinematics glitch or a reading in the wrong frame; a real
        contact beyond ``renormalise_radius`` but within this reach renormalises the model.
    contradiction_depth : float
        A contact that lies deeper than this inside the predicted object (normalised units,
        i.e. a fraction of the initial cloud's radius; first-order depth −f/‖∇f‖ before the
        update) is flagged ``contradicts_model`` in its touch record. It is still added to the
        model with the usual touch noise: a touch is the most direct measurement there is, and
        a contact far inside the prediction is usually a real surface the camera could not see
        (a concavity). The flag lets the user audit or drop such touches.
    """

    use_free_space: bool = param(True, Boolean())
    free_space_per_touch: int = param(3, Integer(low=0))
    inside_depth_m: float = param(0.001, NON_NEGATIVE)
    inside_per_touch: int = param(3, Integer(low=1))
    use_normals: bool = param(False, Boolean())
    normals_per_touch: int = param(5, Integer(low=1))
    naive_probe_directions: int = param(14, Integer(low=0))
    min_initial_contacts: int = param(3, Integer(low=_MIN_FIT_POINTS))
    renormalise_radius: float = param(1.6, POSITIVE)
    planner_retries: int = param(2, Integer(low=0))
    contradiction_depth: float = param(0.2, POSITIVE)
    max_reach: float = param(5.0, POSITIVE)

    _relations = (Ordered("renormalise_radius", "max_reach"),)

    @classmethod
    def paper(cls) -> ExplorerParams:
        """The original's: no free-space or inside points (every value spelled out)."""
        return cls(use_free_space=False, free_space_per_touch=2, inside_depth_m=0.0,
                   inside_per_touch=3, use_normals=False,
                   normals_per_touch=5, naive_probe_directions=14,
                   min_initial_contacts=3, renormalise_radius=1.6, planner_retries=2,
                   contradiction_depth=0.2, max_reach=5.0)


class RefusedObservation(ValueError):
    """``Explorer.observe`` refused an observation; the model and the session log's accepted
    touches are as before, the action is still pending."""


@dataclass(frozen=True)
class TouchRecord:
    """One executed action and what came of it.

    ``index`` counts from 0 (the session log's ``touch``); ``to_dict`` also gives ``touch`` =
    ``index`` + 1, the number the history, the report and the frame after it use.

    ``extra`` holds ``depth_inside_m`` (how deep the deepest contact lay inside the predicted
    object before the update, metres; 0 when every contact was outside, None without contacts
    or model), ``contradicts_model`` (``depth_inside_m`` above
    ``ExplorerParams.contradiction_depth``), ``prediction_error_m``
    (:func:`gpatlas.actions.prediction_error_m`; None without contacts or for the first,
    unplanned touches) and ``contact_z_rms``: the RMS over the contacts of
    :meth:`~gpatlas.gp.shape.ShapeModel.standardised_surface_value` before the update (None
    without contacts or model), ≈ 1 where the model's uncertainty is calibrated.
    """

    index: int
    action: dict
    observation: Observation
    plan_status: str
    variance_target: float
    max_variance: float
    time_plan_s: float
    time_update_s: float
    n_points: int
    renormalised: bool = False
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"index": self.index, "touch": self.index + 1, "action": self.action,
                "observation": self.observation.to_dict(), "plan_status": self.plan_status,
                "variance_target": self.variance_target, "max_variance": self.max_variance,
                "time_plan_s": self.time_plan_s, "time_update_s": self.time_update_s,
                "n_points": self.n_points, "renormalised": self.renormalised,
                **self.extra}


@dataclass(frozen=True)
class ExplorationResult:
    """Summary of an exploration (no ground truth in here: see ``gpatlas.eval``)."""

    strategy: str
    touches: int
    contacts: int
    converged: bool
    stop_reason: str
    max_variance: float
    time_plan_s: float
    time_update_s: float
    n_points: int
    records: tuple[TouchRecord, ...]

    @property
    def touch_z_rms(self) -> float:
        """The calibration check a robot can make: the RMS over the touches with contacts of
        their ``contact_z_rms`` — how many standard deviations the model before each touch
        put its contacts from its predicted surface. Each touch counts once (a slide's
        contacts along one line are not independent checks). ≈ 1 for a calibrated model,
        below 1 under-confident (σ too wide), above 1 over-confident; NaN without a contact
        on a fitted model."""
        z = [r.extra["contact_z_rms"] for r in self.records
             if r.extra.get("contact_z_rms") is not None]
        return float(np.sqrt(np.mean(np.square(z)))) if z else float("nan")

    @property
    def verification_touches(self) -> int:
        """Touches made to verify a stop (``StopCriteria.verify_touches``)."""
        return sum(r.plan_status == VERIFY for r in self.records)

    @property
    def verification_failures(self) -> int:
        """Verification touches that met the object beyond the tolerance (each ended a
        round)."""
        return sum(r.plan_status == VERIFY and not r.extra["verification_passed"]
                   for r in self.records)


class TimeoutProbe:
    """A probe wrapper that gives up on an ``execute`` call after ``timeout_s`` seconds.

    The call runs in a daemon thread; if it has not returned within the limit, an ``"error"``
    observation saying so is returned and the explorer goes on. Python cannot stop the thread:
    a robot driver must abort its own motion (the wrapper refuses new actions, with an
    ``"error"`` observation, while the timed-out call is still running). Exceptions of the
    wrapped probe propagate (``Explorer.run`` records them as ``"error"``).

    Parameters
    ----------
    probe : Probe
    timeout_s : float
        Time limit of one ``execute`` call, seconds.
    """

    def __init__(self, probe, timeout_s: float):
        self.probe = probe
        self.timeout_s = timeout_s

    @property
    def name(self) -> str:
        return str(getattr(self.probe, "name", type(self.probe).__name__))

    def execute(self, action: Poke | Slide) -> Observation:
        limit = positive(self.timeout_s, "TimeoutProbe.timeout_s")
        busy = getattr(self, "busy_", None)
        if busy is not None:
            busy.join(limit)
            if busy.is_alive():
                return Observation(status="error", message=(
                    f"probe still busy with an action that timed out "
                    f"(TimeoutProbe.timeout_s = {limit:g} s)"))
            self.busy_ = None
        box: dict = {}

        def work():
            try:
                box["observation"] = self.probe.execute(action)
            except BaseException as err:  # handed to the caller's thread below
                box["error"] = err

        worker = threading.Thread(target=work, name="gpatlas-probe", daemon=True)
        worker.start()
        worker.join(limit)
        if worker.is_alive():
            self.busy_ = worker
            return Observation(status="error", message=(
                f"probe timed out after {limit:g} s (TimeoutProbe.timeout_s)"))
        if "error" in box:
            raise box["error"]
        return box["observation"]


def _generator(state: dict) -> np.random.Generator:
    """A Generator whose bit generator has ``state`` (a ``bit_generator.state`` dict)."""
    name = state.get("bit_generator") if isinstance(state, dict) else None
    cls = getattr(np.random, str(name), None)
    if cls is None or not isinstance(cls, type) or not issubclass(cls, np.random.BitGenerator):
        raise ValueError(f"unknown bit generator {name!r} in the session log")
    bit = cls()
    bit.state = state
    return np.random.Generator(bit)


def _params_of(strategy, gp_params, stop, params) -> dict:
    strategy_params = getattr(strategy, "atlas_params", None)
    return {"gp": (gp_params or GPParams()).to_dict(), "stop": (stop or StopCriteria()).to_dict(),
            "explorer": (params or ExplorerParams()).to_dict(),
            "strategy": getattr(strategy, "name", "custom"),
            "atlas": strategy_params.to_dict() if strategy_params is not None else None,
            "surface_resolution": getattr(strategy, "resolution", None)}


#: Parameters added to gpatlas with a default that changes what a run does, and the value
#: that reproduces the runs logged before they existed. (``amplitude`` came before its prior:
#: the touches' amplitude of those logs is their mean alone.)
_VALUE_BEFORE_ADDED = {"atlas": {"roots": {"slide_on_m": 0.0, "slide_on_min_m": 0.01}},
                       "gp": {"amplitude": "likelihood", "amplitude_prior_touches": 0}}


def with_added_defaults(logged: dict) -> dict:
    """Logged parameters with each GP, stop, explorer and atlas parameter added to gpatlas
    since the log was written: at its value in ``_VALUE_BEFORE_ADDED``, else at its default,
    which keeps the behaviour of before it. So the logged run used it (the replay warns if
    the model comes out different)."""
    out = dict(logged)
    for key, cls in (("gp", GPParams), ("stop", StopCriteria), ("explorer", ExplorerParams),
                     ("atlas", AtlasParams)):
        if isinstance(out.get(key), dict):
            out[key] = _filled(out[key], cls().to_dict(), _VALUE_BEFORE_ADDED.get(key, {}))
    return out


def _filled(logged: dict, defaults: dict, before: dict) -> dict:
    """``logged`` with every key of ``defaults`` it lacks, nested groups too (``before``'s
    value where it has one)."""
    out = dict(logged)
    for name, default in defaults.items():
        if isinstance(default, dict):
            group = out.get(name, {})
            if isinstance(group, dict):
                out[name] = _filled(group, default, before.get(name, {}))
        elif name not in out:
            out[name] = before.get(name, default)
    return out


def _plan_summary(proposal, retries: int) -> dict | None:
    if proposal is None:
        return None
    plan = proposal.plan
    return {"status": proposal.status, "converged": bool(proposal.converged),
            "max_variance": float(proposal.max_variance), "time_s": float(proposal.time_s),
            "retries": int(retries),
            "atlas": plan.to_dict() if plan is not None and plan.frame is not None else None}


class Explorer:
    """Algorithm 4: plan and execute touches until the shape is known within the target.

    Parameters
    ----------
    strategy : object with ``name`` and ``propose(model, rng, goal)``
    gp_params : GPParams, optional
    stop : StopCriteria, optional
    params : ExplorerParams, optional
    rng : numpy.random.Generator or int, optional
        Every random choice of the strategies draws from it (a run is reproducible from it).

    Attributes
    ----------
    model_ : ShapeModel
    records_ : list of TouchRecord
    stop_reason_ : str or None
        Set when ``propose`` returns None.
    last_proposal_ : Proposal or None
    session_ : SessionLog or None
        The open session log (``start(log=...)``, ``from_log``, ``resume``).
    """

    def __init__(self, strategy, gp_params: GPParams | None = None,
                 stop: StopCriteria | None = None, params: ExplorerParams | None = None,
                 rng=None):
        self.strategy = strategy
        self.gp_params = gp_params
        self.stop = stop
        self.params = params
        self.rng = rng

    # ------------------------------------------------------------ set-up
    def start(self, cloud=None, workspace_center=None, workspace_radius: float = 0.15,
              source: str = "camera", log=None, log_meta: dict | None = None,
              viewpoint=None) -> Explorer:
        """Begin from an initial surface cloud, or, if it is empty or None, with naive probes
        towards ``workspace_center`` from ``workspace_radius`` away.

        Parameters
        ----------
        cloud : (n, 3) float, metres, optional
            Object surface points (robot frame). NaN/inf raise ``ValueError``; duplicates are
            merged and clouds above ``GPParams.max_points`` voxel-downsampled by the shape
            model (with a warning). Clean raw sensor clouds first with
            ``gpatlas.perception.clean.clean_cloud`` (outliers, units, size).
        workspace_center : (3,) float, metres, optional
            Needed when ``cloud`` has fewer than 3 points.
        workspace_radius : float
            Distance of the naive probes' targets from the centre, metres.
        source : str
            ``"camera"`` or ``"touch"``: the noise of the initial points.
        log : str or Path, optional
            Create a session log there (``ValueError`` if the file exists); every observation
            is committed to it before the model update.
        log_meta : dict, optional
            Extra JSON-able metadata for the log (e.g. how to rebuild the probe).
        viewpoint : (3,) float, metres, optional
            Where the camera that saw ``cloud`` was (the cloud's frame). With it, the cloud's
            normals are estimated (:func:`gpatlas.perception.normals.estimate_normals`) and
            ``GPParams.camera_normals`` of them become normal observations.

        Returns
        -------
        self
        """
        self.close()  # a log of an earlier start
        self.stop_ = self.stop or StopCriteria()
        self.params_ = self.params or ExplorerParams()
        self.rng_ = self.rng if isinstance(self.rng, np.random.Generator) \
            else np.random.default_rng(self.rng)
        self.records_: list[TouchRecord] = []
        self.stop_reason_ = None
        self.last_proposal_ = None
        self.session_ = None
        self._to_replay: list[LogEntry] = []
        self._targets = self.stop_.targets()
        self._target_index = 0
        self._failures = 0
        self._pending = None
        self._check = None
        self._verification_surface = None
        self._naive: list[Poke] = []
        self._initial_contacts = np.zeros((0, 3))
        self.model_ = ShapeModel(self.gp_params)
        rng_initial = self.rng_.bit_generator.state
        pts = as_points(cloud if cloud is not None else [], "initial cloud")
        start_args = {"workspace_center": None, "workspace_radius": float(workspace_radius),
                      "source": source}
        normals = None
        if viewpoint is not None:
            eye = as_points(viewpoint, "viewpoint", allow_empty=False)[0]
            start_args["viewpoint"] = eye.tolist()
            if len(pts) >= _MIN_FIT_POINTS and self.model_.params_.camera_normals:
                normals = estimate_normals(pts, eye)
        self._start = (pts, source, normals)
        self._workspace = None
        if len(pts) >= _MIN_FIT_POINTS:
            self.model_.fit(pts, source=source, normals=normals)
        else:
            if workspace_center is None:
                raise ValueError(f"an initial cloud of at least {_MIN_FIT_POINTS} points or a "
                                 "workspace_center for naive probing is needed")
            centre = as_points(workspace_center, "workspace_center")[0]
            radius = positive(workspace_radius, "workspace_radius")
            dirs = fibonacci_sphere(self.params_.naive_probe_directions)
            self._naive = [Poke(centre + radius * d, -d) for d in dirs]
            self._initial_contacts = pts
            self._workspace = (centre, radius)
            start_args["workspace_center"] = centre.tolist()
        if log is not None:
            seed = self.rng if isinstance(self.rng, int | np.integer) else None
            meta = {**(log_meta or {}), "package_version": gpatlas.__version__,
                    "params": self.params_dict(), "strategy": self.params_dict()["strategy"],
                    "seed": None if seed is None else int(seed), "rng_initial": rng_initial,
                    "start": start_args}
            self.session_ = SessionLog.create(log, meta, pts)
        return self

    @classmethod
    def from_log(cls, path, strategy=None, gp_params: GPParams | None = None,
                 stop: StopCriteria | None = None, params: ExplorerParams | None = None
                 ) -> Explorer:
        """The explorer of a session log as it was right after ``start``, with the log open
        and its observations waiting for :meth:`replay` (``propose`` refuses until then).

        Parameters
        ----------
        path : str or Path
            The session log.
        strategy, gp_params, stop, params : optional
            None: as logged (a strategy is rebuilt by name with the logged atlas parameters;
            a custom strategy must be passed). Given: they must equal the logged ones, else
            ``ValueError`` naming every differing key.

        Returns
        -------
        Explorer
        """
        from gpatlas.explore.strategies import make_strategy

        log = SessionLog.open(path, lock=True)
        try:
            meta = log.meta()
            logged = with_added_defaults(meta["params"])
            try:
                if strategy is None:
                    atlas = AtlasParams(**logged["atlas"]) if logged["atlas"] else None
                    strategy = make_strategy(logged["strategy"], atlas)
                gp_params = gp_params or GPParams(**logged["gp"])
                stop = stop or StopCriteria(**logged["stop"])
                params = params or ExplorerParams(**logged["explorer"])
            except TypeError as err:
                raise ValueError(f"{log.path}: logged parameters do not fit this gpatlas "
                                 f"({err})") from None
            refuse_resume(log.path, differences(logged, _params_of(strategy, gp_params, stop,
                                                                   params)))
            if meta.get("package_version") != gpatlas.__version__:
                warnings.warn(f"{log.path} was written by gpatlas "
                              f"{meta.get('package_version')}, this is {gpatlas.__version__}: "
                              "the replayed model may differ", UserWarning, stacklevel=2)
            explorer = cls(strategy, gp_params, stop, params, _generator(meta["rng_initial"]))
            explorer.start(log.initial_cloud(), **meta["start"])
        except BaseException:
            log.close()
            raise
        explorer.session_ = log
        explorer._to_replay = log.entries()
        return explorer

    @classmethod
    def resume(cls, path, strategy=None, gp_params: GPParams | None = None,
               stop: StopCriteria | None = None, params: ExplorerParams | None = None,
               callback=None) -> Explorer:
        """Rebuild an exploration from its session log and continue it.

        ``from_log(...)`` then ``replay(callback)``: the model is rebuilt by re-applying every
        logged observation with the same update code, the random generator, the variance
        target schedule and the failure count are restored, and ``propose()`` continues as
        the interrupted run would have (the touch that was in flight is planned again).
        Works for a finished run too (replaying it gives the same model).
        """
        return cls.from_log(path, strategy, gp_params, stop, params).replay(callback)

    def replay(self, callback=None) -> Explorer:
        """Re-apply the observations of the log opened by :meth:`from_log`.

        ``callback(explorer, record)`` is called after each, as in :meth:`run`. A replay that
        does not reproduce the logged counts (training points, renormalisation, failures)
        warns: the code or its dependencies changed since the log was written.
        """
        entries, self._to_replay = self._to_replay, []
        for entry in entries:
            action = action_from_dict(entry.action)
            obs = Observation.from_dict(entry.observation)
            if entry.plan_status == "naive":
                if not self._naive or self._naive[0].to_dict() != entry.action:
                    raise ValueError(f"{self.session_.path}: touch {entry.touch} was a naive "
                                     "probe this explorer would not make")
                self._naive.pop(0)
            self._target_index = entry.target_index
            if not entry.completed:  # killed between the observation's commit and the update's
                try:
                    record = self._apply_or_restore(action, obs, entry.plan_status,
                                                    entry.max_variance, entry.time_plan_s)
                except RefusedObservation as err:
                    self.session_.withdraw(entry.touch, str(err))
                    warnings.warn(f"{self.session_.path}: {err}", UserWarning, stacklevel=2)
                    break  # the last entry: nothing after it was logged
                self.session_.complete(record.index, record.n_points, record.renormalised,
                                       record.time_update_s, record.extra)
            else:
                record = self._apply(action, obs, entry.plan_status, entry.max_variance,
                                     entry.time_plan_s, entry.time_update_s)
                if (record.n_points, record.renormalised) != (entry.n_points,
                                                              entry.renormalised):
                    warnings.warn(f"{self.session_.path}: replay of touch {entry.touch} gives "
                                  f"{record.n_points} training points (log: {entry.n_points})"
                                  "; the model differs from the logged run", UserWarning,
                                  stacklevel=2)
            if entry.failures != self._failures:
                warnings.warn(f"{self.session_.path}: replay of touch {entry.touch} counts "
                              f"{self._failures} consecutive failures (log: {entry.failures})",
                              UserWarning, stacklevel=2)
            if callback is not None:
                callback(self, record)
        if self.records_:
            last = entries[len(self.records_) - 1]
            self.rng_.bit_generator.state = last.rng_state
            self._target_index = last.target_index
        return self

    def close(self) -> None:
        """Close the session log (if any)."""
        if getattr(self, "session_", None) is not None:
            self.session_.close()

    @property
    def fitted(self) -> bool:
        return hasattr(self.model_, "gp_")

    @property
    def variance_target_(self) -> float:
        return self._targets[self._target_index]

    @property
    def goal_(self) -> Goal:
        """The goal the strategy is asked to meet now (the schedule's current V_max, or the
        tolerance)."""
        return self.stop_.goal(self.variance_target_)

    # ------------------------------------------------------------ stepping
    def propose(self) -> Poke | Slide | None:
        """The next action, or None when exploration is over (see ``stop_reason_``).

        Calling it again before ``observe`` returns the same pending action.
        """
        if self._to_replay:
            raise RuntimeError("the session log has observations to replay: call replay() "
                               "first (or use Explorer.resume)")
        if self._pending is not None:
            return self._pending[0]
        if self.stop_reason_ is not None:
            return None
        if len(self.records_) >= self.stop_.max_touches:
            return self._finish("max_touches")
        if self._failures >= self.stop_.max_consecutive_failures > 0:
            return self._finish("consecutive_failures")
        if not self.fitted:
            return self._propose_naive()
        if self.model_.n_points_ + 1 > self.model_.params_.max_points:
            return self._finish("max_points")
        verified = self._verified_so_far()
        if verified is not None:
            return self._verify_or_stop(verified)
        if self._band_within_tolerance():
            return self._verify_or_stop(0)
        t0 = time.perf_counter()
        retries = 0
        while True:
            proposal = self.strategy.propose(self.model_, self.rng_, self.goal_)
            self.last_proposal_ = proposal
            if proposal.action is not None:
                break
            if not proposal.converged:
                if retries >= self.params_.planner_retries:
                    return self._finish(f"planner_{proposal.status}")
                retries += 1  # plan again: the strategy draws new random numbers
                continue
            if self._target_index + 1 >= len(self._targets):
                return self._verify_or_stop(0)
            self._target_index += 1  # the original's schedule: lower the target, re-plan
        self._pending = (proposal.action, proposal, time.perf_counter() - t0,
                         self.rng_.bit_generator.state, self._target_index, time.time(),
                         retries)
        return proposal.action

    def _band_within_tolerance(self) -> bool:
        """The scheduled band check (``StopCriteria.band_every``): True when it is due and
        the whole band lies within the tolerance."""
        goal, every = self.goal_, self.stop_.band_every
        return (goal.is_tolerance and every > 0 and len(self.records_) % every == 0
                and self._band_check().within(goal.tolerance_m))

    def _band_check(self):
        """The band check of the model as it is now (computed once per model state)."""
        if self._check is None or self._check[0] != len(self.records_):
            self._check = (len(self.records_), band_check(self.model_))
        return self._check[1]

    def _surface_to_verify(self):
        """The predicted surface verification touches graze (once per model state)."""
        cached = self._verification_surface
        if cached is None or cached[0] != len(self.records_):
            self._verification_surface = (len(self.records_), verification_surface(self.model_))
        return self._verification_surface[1]

    def _verified_so_far(self) -> int | None:
        """How many verification touches of the round in progress have passed (None: no
        round is in progress). Read from the records, so a resumed run continues its round."""
        last = self.records_[-1] if self.records_ else None
        if last is None or last.plan_status != VERIFY or not last.extra["verification_passed"]:
            return None
        return int(last.extra["verification"])

    def _verify_or_stop(self, verified: int):
        """Stop as converged once ``StopCriteria.verify_touches`` verification touches have
        passed (at once when it is 0 or the goal is a variance target), else propose the
        next one."""
        if verified >= self.stop_.verify_touches or not self.goal_.is_tolerance:
            return self._finish("converged")
        t0 = time.perf_counter()
        action = grazing_poke(self.model_, self._surface_to_verify(), self.goal_.tolerance_m,
                              self.rng_, self.stop_.verify_far_fraction)
        if action is None:  # no predicted surface to graze: nothing left to verify against
            return self._finish("converged")
        proposal = Proposal(action, converged=False, max_variance=float("nan"), status=VERIFY)
        self._pending = (action, proposal, time.perf_counter() - t0,
                         self.rng_.bit_generator.state, self._target_index, time.time(), 0)
        return action

    def _propose_naive(self):
        if not self._naive:
            return self._finish("no_initial_contact")
        action = self._naive.pop(0)
        self._pending = (action, None, 0.0, self.rng_.bit_generator.state, self._target_index,
                         time.time(), 0)
        return action

    def observe(self, observation: Observation) -> TouchRecord:
        """Add what the probe felt for the last proposed action, update the model.

        A transaction: the observation is validated (:meth:`refusal`), committed to the
        session log (if any), and the model updated. If validation or the update fails, the
        model and the log's accepted touches stay as they were (the reading is kept in the
        log's ``refused`` table), :class:`RefusedObservation` names the problem and the
        action stays pending: observe a corrected reading, or ``propose()`` returns the same
        action again. If the log's commit itself fails (e.g. a full disk) that exception
        propagates and the action stays pending too.
        """
        if self._to_replay:
            raise RuntimeError("observe() before replay(): the session log has observations "
                               "to replay first")
        if self._pending is None:
            raise RuntimeError("observe() called without a pending action from propose()")
        if not isinstance(observation, Observation):
            raise TypeError(f"observe() needs an Observation, got {type(observation).__name__}")
        action, proposal, t_plan, rng_state, target_index, t_proposed, retries = self._pending
        touch = len(self.records_)
        problem = self.refusal(observation)
        if problem is not None:
            message = f"touch {touch} refused: {problem}"
            if self.session_ is not None:
                self.session_.refuse(touch, action.to_dict(), observation.to_dict(), message)
            raise RefusedObservation(message)
        plan_status = proposal.status if proposal else "naive"
        max_variance = float(proposal.max_variance) if proposal else float("nan")
        if self.session_ is not None:
            self.session_.append(LogEntry(
                touch=touch, action=action.to_dict(),
                observation=observation.to_dict(), plan_status=plan_status,
                plan=_plan_summary(proposal, retries), rng_state=rng_state,
                target_index=target_index,
                failures=self._failures_after(observation, plan_status),
                variance_target=self._targets[target_index], max_variance=max_variance,
                time_plan_s=t_plan, t_proposed=t_proposed, t_observed=time.time()))
        try:
            record = self._apply_or_restore(action, observation, plan_status, max_variance,
                                            t_plan)
        except RefusedObservation as err:
            if self.session_ is not None:
                self.session_.withdraw(touch, str(err))
            raise
        self._pending = None
        if self.session_ is not None:
            self.session_.complete(record.index, record.n_points, record.renormalised,
                                   record.time_update_s, record.extra)
        return record

    def refusal(self, obs: Observation) -> str | None:
        """Why ``observe`` would refuse ``obs`` before updating anything, or None.

        Refused: a contact beyond ``ExplorerParams.max_reach`` of the model's frame (or, before
        the model is fitted, of the naive probes' workspace), and a touch that could add more
        training points than ``GPParams.max_points`` leaves room for. (NaN/inf values and
        inconsistent shapes are refused by ``Observation`` itself.)
        """
        if obs.status == "error":
            return None  # an error adds nothing to the model
        if obs.n_contacts:
            if self.fitted:
                centre, unit = self.model_.frame_.centre, self.model_.frame_.scale
                where = "the model's frame origin"
            elif self._workspace is not None:
                centre, unit = self._workspace
                where = "the workspace centre"
            else:  # not fitted, no workspace: contacts wait for the fit, nothing to compare
                centre = None
            if centre is not None:
                dist = np.linalg.norm(obs.contacts - centre, axis=1)
                far = int(np.argmax(dist))
                reach = self.params_.max_reach * unit
                if dist[far] > reach:
                    return (f"contact {np.round(obs.contacts[far], 4).tolist()} lies "
                            f"{dist[far]:.3g} m from {where} {np.round(centre, 4).tolist()}, "
                            f"beyond ExplorerParams.max_reach = {self.params_.max_reach:g} "
                            f"x {unit:.3g} m = {reach:.3g} m (a kinematics glitch or a "
                            "reading in another frame?)")
        if self.fitted:
            room = self.model_.params_.max_points - self.model_.n_points_
            needed = self._points_added_at_most(obs)
            if needed > room:
                return (f"it could add {needed} training points, the model has room for "
                        f"{room} under GPParams.max_points = {self.model_.params_.max_points}")
        return None

    def _points_added_at_most(self, obs: Observation) -> int:
        """Training points ``obs`` may add (duplicates merged away are not subtracted)."""
        free = 0
        if self.params_.use_free_space and len(obs.free_space):
            k = self.params_.free_space_per_touch
            free = len(obs.free_space) if k == 0 else min(k, len(obs.free_space))
        return obs.n_contacts + free + len(self._inside_rows(obs)) \
            + 3 * len(self._normal_rows(obs))

    def _inside_rows(self, obs: Observation) -> np.ndarray:
        """Indices of the contacts behind which an inside point is added (evenly spread, at
        most ``inside_per_touch``; none when ``inside_depth_m`` is 0)."""
        if self.params_.inside_depth_m <= 0 or not obs.n_contacts:
            return np.zeros(0, dtype=int)
        return spread_indices(obs.n_contacts, self.params_.inside_per_touch)

    def _normal_rows(self, obs: Observation) -> np.ndarray:
        """Indices of the contacts whose normals are added (evenly spread, at most
        ``normals_per_touch``; none without ``use_normals`` or without normals)."""
        if not self.params_.use_normals or obs.contact_normals is None or not obs.n_contacts:
            return np.zeros(0, dtype=int)
        return spread_indices(obs.n_contacts, self.params_.normals_per_touch)

    def _apply_or_restore(self, action, obs: Observation, plan_status: str,
                          max_variance: float, t_plan: float) -> TouchRecord:
        """:meth:`_apply`, or, if the model update fails, the model rebuilt as it was and
        :class:`RefusedObservation` naming the failure."""
        try:
            return self._apply(action, obs, plan_status, max_variance, t_plan)
        except MemoryError:
            # Not the reading's fault, and the process is about to die: leave the touch in
            # the log uncompleted, so that a resume replays it.
            raise
        except Exception as err:
            self._rebuild_model()
            raise RefusedObservation(
                f"touch {len(self.records_)} refused: the model update failed "
                f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}); "
                "the model is as before the touch") from err

    def _rebuild_model(self) -> None:
        """The model as the accepted touches made it: fitted from the start cloud again and
        every record's observation re-applied with the update code (as ``replay`` does; the
        update is deterministic, so the result is the model before the failed touch)."""
        cloud, source, normals = self._start
        self.model_ = ShapeModel(self.gp_params)
        self._initial_contacts = cloud if len(cloud) < _MIN_FIT_POINTS else np.zeros((0, 3))
        with warnings.catch_warnings():  # they were shown the first time
            warnings.simplefilter("ignore")
            if len(cloud) >= _MIN_FIT_POINTS:
                self.model_.fit(cloud, source=source, normals=normals)
            for record in self.records_:
                self._update(action_from_dict(record.action), record.observation,
                             record.plan_status)

    def _apply(self, action, obs: Observation, plan_status: str, max_variance: float,
               t_plan: float, time_update_s: float | None = None) -> TouchRecord:
        """The one update code path (used by ``observe`` and ``replay``)."""
        extra = self._check_against_model(obs)
        extra["prediction_error_m"] = None if plan_status in ("naive", VERIFY) \
            else prediction_error_m(action, obs)
        if plan_status == VERIFY:
            extra.update(self._verification(obs))
        t0 = time.perf_counter()
        renormalised = self._update(action, obs, plan_status)
        t_update = time.perf_counter() - t0 if time_update_s is None else float(time_update_s)
        self._failures = self._failures_after(obs, plan_status)
        record = TouchRecord(
            index=len(self.records_), action=action.to_dict(), observation=obs,
            plan_status=plan_status, variance_target=self.variance_target_,
            max_variance=max_variance, time_plan_s=t_plan, time_update_s=t_update,
            n_points=self.model_.n_points_ if self.fitted else 0, renormalised=renormalised,
            extra=extra)
        self.records_.append(record)
        return record

    def _failures_after(self, obs: Observation, plan_status: str) -> int:
        """The consecutive failures once ``obs`` is applied: a contact resets them, a touch
        without one adds one — except a verification touch's, which is meant to meet nothing
        and says nothing about what the probe can reach."""
        if obs.n_contacts:
            return 0
        return self._failures + (plan_status != VERIFY)

    def _check_against_model(self, obs: Observation) -> dict:
        """How deep the contacts lie inside the predicted object, and by how many standard
        deviations the model misplaced them (before the update)."""
        if not self.fitted or obs.n_contacts == 0 or obs.status == "error":
            return {"depth_inside_m": None, "contradicts_model": False, "contact_z_rms": None}
        f = self.model_.value(obs.contacts)
        g = np.linalg.norm(self.model_.gradient(obs.contacts), axis=1)
        depth = float(max(0.0, np.max(-f / np.maximum(g, _MIN_GRADIENT_PER_M))))
        limit = self.params_.contradiction_depth * self.model_.frame_.scale
        z = self.model_.standardised_surface_value(obs.contacts, "touch")
        return {"depth_inside_m": depth, "contradicts_model": bool(depth > limit),
                "contact_z_rms": float(np.sqrt(np.mean(z**2)))}

    def _verification(self, obs: Observation) -> dict:
        """A verification touch judged against the model before its update: its round
        index, its farthest contact's distance from the predicted surface, and whether that
        lies within the tolerance."""
        before = self._verified_so_far()
        error = verification_error_m(self._surface_to_verify(), obs.contacts)
        return {"verification": 1 if before is None else before + 1,
                "verification_error_m": error,
                "verification_passed": bool(obs.status != "error"
                                            and error <= self.goal_.tolerance_m)}

    def _update(self, action, obs: Observation, plan_status: str) -> bool:
        if obs.status == "error":
            return False
        if not self.fitted:
            self._initial_contacts = np.vstack([self._initial_contacts, obs.contacts])
            if len(self._initial_contacts) >= self.params_.min_initial_contacts:
                try:
                    self.model_.fit(self._initial_contacts, source="touch")
                except ValueError:  # e.g. fewer than 3 distinct contacts: wait for more
                    self.model_ = ShapeModel(self.gp_params)
            return False
        if obs.n_contacts:
            self.model_.add_surface(obs.contacts, source="touch")
        rows = self._normal_rows(obs)
        if len(rows):
            self.model_.add_normals(obs.contacts[rows], obs.contact_normals[rows])
        if self._adds_free_space(plan_status) and len(obs.free_space):
            keep = self._contradicted_free_space(obs)
            self.model_.add_free_space(obs.free_space[keep], obs.free_space_clearance[keep])
        inside = self._inside_rows(obs)
        if len(inside):
            contacts = obs.contacts[inside]
            self.model_.add_inside(contacts + self.params_.inside_depth_m
                                   * approach_directions(action, contacts))
        if obs.n_contacts:
            u = self.model_.frame_.to_normalised(obs.contacts)
            if np.max(np.linalg.norm(u, axis=1)) > self.params_.renormalise_radius:
                warnings.warn("contact far outside the initial frame: renormalising the "
                              "shape model (refit from scratch)", NumericalWarning,
                              stacklevel=3)
                self.model_.renormalise()
                return True
        return False

    def _adds_free_space(self, plan_status: str) -> bool:
        """Whether a touch planned with ``plan_status`` adds its free-space points."""
        return self.params_.use_free_space and (plan_status != VERIFY
                                                or self.stop_.verify_free_space)

    def _contradicted_free_space(self, obs: Observation) -> np.ndarray:
        """Indices of the free-space points worth adding: where the probe passed but the model
        allows the surface (|μ| ≤ 1.96 σ) or puts the inside (μ < 0) — a phantom lid over an
        open container, say. At most ``free_space_per_touch`` of them (0: all), spread evenly
        along the path; the others add nothing the model does not already believe."""
        f, var = self.model_.value_and_variance(obs.free_space)
        candidates = np.flatnonzero(f <= Z95 * np.sqrt(np.maximum(var, 0.0)))
        k = self.params_.free_space_per_touch
        if k and len(candidates) > k:
            candidates = candidates[spread_indices(len(candidates), k)]
        return candidates

    def _finish(self, reason: str):
        self.stop_reason_ = reason
        return None

    # ------------------------------------------------------------ batch
    def run(self, probe, callback=None) -> ExplorationResult:
        """Propose, execute with ``probe``, observe, until a stop criterion holds.

        ``callback(explorer, record)`` is called after every touch (progress bars, metrics);
        a probe that raises is recorded as an ``error`` observation and the loop goes on
        (wrap a probe that may hang in :class:`TimeoutProbe`).
        """
        while (action := self.propose()) is not None:
            try:
                obs = probe.execute(action)
            except Exception as err:  # a real probe may fail in any way: record, go on
                obs = Observation(status="error", message=f"{type(err).__name__}: {err}")
            try:
                record = self.observe(obs)
            except RefusedObservation as err:  # the reading is kept as refused: go on
                record = self.observe(Observation(status="error", message=str(err)))
            if callback is not None:
                callback(self, record)
        return self.result()

    def result(self) -> ExplorationResult:
        """Summary so far."""
        planned = [r for r in self.records_ if r.plan_status != "naive"]
        last = self.last_proposal_
        if last is not None:
            max_variance = float(last.max_variance)
        else:  # resumed from a log: the last logged proposal
            max_variance = self.records_[-1].max_variance if self.records_ else float("nan")
        return ExplorationResult(
            strategy=getattr(self.strategy, "name", type(self.strategy).__name__),
            touches=len(self.records_),
            contacts=int(sum(r.observation.n_contacts for r in self.records_)),
            converged=self.stop_reason_ == "converged",
            stop_reason=self.stop_reason_ or "running",
            max_variance=max_variance,
            time_plan_s=float(np.mean([r.time_plan_s for r in planned])) if planned else 0.0,
            time_update_s=float(np.mean([r.time_update_s for r in planned])) if planned
            else 0.0,
            n_points=self.model_.n_points_ if self.fitted else 0,
            records=tuple(self.records_))

    def params_dict(self) -> dict:
        """Every parameter in use, JSON-able."""
        return _params_of(self.strategy, self.model_.params_, self.stop_, self.params_)
