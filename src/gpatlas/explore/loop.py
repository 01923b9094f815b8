"""The exploration loop (paper Algorithm 4): model → plan → touch → update, until known.

Robots drive it step by step::

    explorer = Explorer(strategy).start(cloud)
    while (action := explorer.propose()) is not None:
        explorer.observe(robot.execute(action))

``run(probe)`` is exactly that loop. The explorer sees observations only, never the object.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from gpatlas._validate import NumericalWarning, as_points, positive
from gpatlas.explore.actions import Observation, Poke, Slide
from gpatlas.geometry import fibonacci_sphere
from gpatlas.gp.shape import GPParams, ShapeModel

__all__ = ["ExplorationResult", "Explorer", "ExplorerParams", "StopCriteria", "TouchRecord"]


@dataclass(frozen=True)
class StopCriteria:
    """When exploration stops (Algorithm 4, line 5, plus the robot's safety rules).

    Parameters
    ----------
    variance_target : float
        V_max: stop when the strategy finds no point of the predicted surface above it.
    max_touches : int
        Touch budget (tactile actions executed).
    max_consecutive_failures : int
        Stop after this many touches in a row without contact (regions the probe cannot
        reach, e.g. occluded by a grasping hand).
    schedule_start : float or None
        The original's variance-target schedule: start at this target and lower it by
        ``schedule_step`` each time the strategy finds nothing, down to ``variance_target``.
        None: use ``variance_target`` from the start.
    schedule_step : float
    """

    variance_target: float = 0.1
    max_touches: int = 100
    max_consecutive_failures: int = 8
    schedule_start: float | None = None
    schedule_step: float = 0.1

    def __post_init__(self):
        positive(self.variance_target, "StopCriteria.variance_target")
        positive(self.schedule_step, "StopCriteria.schedule_step")
        if self.schedule_start is not None:
            positive(self.schedule_start, "StopCriteria.schedule_start")
        for name in ("max_touches", "max_consecutive_failures"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"StopCriteria.{name} must be an integer >= 0, got {v!r}")

    def targets(self) -> list[float]:
        """The sequence of variance targets, ending with ``variance_target``."""
        if self.schedule_start is None or self.schedule_start <= self.variance_target:
            return [self.variance_target]
        n = int(np.ceil((self.schedule_start - self.variance_target) / self.schedule_step
                        - 1e-9))
        steps = [self.schedule_start - k * self.schedule_step for k in range(n)]
        return [t for t in steps if t > self.variance_target] + [self.variance_target]


@dataclass(frozen=True)
class ExplorerParams:
    """How observations are turned into training data.

    Parameters
    ----------
    use_free_space : bool
        Add the free-space points a probe passed through (labelled from the travel distance).
    free_space_per_touch : int
        At most this many free-space points per touch, the ones closest to where the probe
        stopped (0 = all).
    naive_probe_directions : int
        With no initial cloud, poke towards the workspace centre from this many directions
        (Algorithm 4, line 3).
    min_initial_contacts : int
        Contacts needed before the model can be fitted from naive probes.
    renormalise_radius : float
        If a contact lands farther than this from the frame origin (normalised units), call
        ``ShapeModel.renormalise`` (explicit and logged in the touch record).
    """

    use_free_space: bool = False
    free_space_per_touch: int = 2
    naive_probe_directions: int = 14
    min_initial_contacts: int = 3
    renormalise_radius: float = 1.6

    def __post_init__(self):
        for name in ("free_space_per_touch", "naive_probe_directions", "min_initial_contacts"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"ExplorerParams.{name} must be an integer >= 0, got {v!r}")
        if self.min_initial_contacts < 3:
            raise ValueError("ExplorerParams.min_initial_contacts must be >= 3, got "
                             f"{self.min_initial_contacts!r}")
        positive(self.renormalise_radius, "ExplorerParams.renormalise_radius")


@dataclass(frozen=True)
class TouchRecord:
    """One executed action and what came of it."""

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
        return {"index": self.index, "action": self.action,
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


class Explorer:
    """Algorithm 4: plan and execute touches until the shape is known within the target.

    Parameters
    ----------
    strategy : object with ``name`` and ``propose(model, rng, variance_target)``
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
    def start(self, cloud=None, workspace_centre=None, workspace_radius: float = 0.15,
              source: str = "camera") -> Explorer:
        """Begin from an initial surface cloud (metres), or, if it is empty or None, with
        naive probes towards ``workspace_centre`` from ``workspace_radius`` away."""
        self.stop_ = self.stop or StopCriteria()
        self.params_ = self.params or ExplorerParams()
        self.rng_ = self.rng if isinstance(self.rng, np.random.Generator) \
            else np.random.default_rng(self.rng)
        self.records_: list[TouchRecord] = []
        self.stop_reason_ = None
        self.last_proposal_ = None
        self._targets = self.stop_.targets()
        self._target_index = 0
        self._failures = 0
        self._pending = None
        self._initial_contacts = np.zeros((0, 3))
        self.model_ = ShapeModel(self.gp_params)
        pts = as_points(cloud if cloud is not None else [], "initial cloud")
        if len(pts) >= 3:
            self.model_.fit(pts, source=source)
            return self
        if workspace_centre is None:
            raise ValueError("an initial cloud of at least 3 points or a workspace_centre "
                             "for naive probing is needed")
        centre = as_points(workspace_centre, "workspace_centre")[0]
        radius = positive(workspace_radius, "workspace_radius")
        dirs = fibonacci_sphere(self.params_.naive_probe_directions)
        self._naive = [Poke(centre + radius * d, -d) for d in dirs]
        self._initial_contacts = pts
        return self

    @property
    def fitted(self) -> bool:
        return hasattr(self.model_, "gp_")

    @property
    def variance_target_(self) -> float:
        return self._targets[self._target_index]

    # ------------------------------------------------------------ stepping
    def propose(self) -> Poke | Slide | None:
        """The next action, or None when exploration is over (see ``stop_reason_``)."""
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
        t0 = time.perf_counter()
        while True:
            proposal = self.strategy.propose(self.model_, self.rng_, self.variance_target_)
            self.last_proposal_ = proposal
            if proposal.action is not None:
                break
            if not proposal.converged:
                return self._finish(f"planner_{proposal.status}")
            if self._target_index + 1 >= len(self._targets):
                return self._finish("converged")
            self._target_index += 1  # the original's schedule: lower the target, re-plan
        self._pending = (proposal.action, proposal, time.perf_counter() - t0)
        return proposal.action

    def _propose_naive(self):
        if not self._naive:
            return self._finish("no_initial_contact")
        action = self._naive.pop(0)
        self._pending = (action, None, 0.0)
        return action

    def observe(self, observation: Observation) -> TouchRecord:
        """Add what the probe felt for the last proposed action, update the model."""
        if self._pending is None:
            raise RuntimeError("observe() called without a pending action from propose()")
        if not isinstance(observation, Observation):
            raise TypeError(f"observe() needs an Observation, got {type(observation).__name__}")
        action, proposal, t_plan = self._pending
        self._pending = None
        t0 = time.perf_counter()
        renormalised = self._update(observation)
        t_update = time.perf_counter() - t0
        failed = observation.n_contacts == 0
        self._failures = self._failures + 1 if failed else 0
        record = TouchRecord(
            index=len(self.records_), action=action.to_dict(), observation=observation,
            plan_status=proposal.status if proposal else "naive",
            variance_target=self.variance_target_,
            max_variance=proposal.max_variance if proposal else float("nan"),
            time_plan_s=t_plan, time_update_s=t_update,
            n_points=self.model_.n_points_ if self.fitted else 0, renormalised=renormalised)
        self.records_.append(record)
        return record

    def _update(self, obs: Observation) -> bool:
        if obs.status == "error":
            return False
        if not self.fitted:
            self._initial_contacts = np.vstack([self._initial_contacts, obs.contacts])
            if len(self._initial_contacts) >= self.params_.min_initial_contacts:
                self.model_.fit(self._initial_contacts, source="touch")
            return False
        if obs.n_contacts:
            self.model_.add_surface(obs.contacts, source="touch")
        if self.params_.use_free_space and len(obs.free_space):
            keep = np.argsort(obs.free_space_clearance)
            if self.params_.free_space_per_touch:
                keep = keep[: self.params_.free_space_per_touch]
            self.model_.add_free_space(obs.free_space[keep], obs.free_space_clearance[keep])
        if obs.n_contacts:
            u = self.model_.frame_.to_normalised(obs.contacts)
            if np.max(np.linalg.norm(u, axis=1)) > self.params_.renormalise_radius:
                warnings.warn("contact far outside the initial frame: renormalising the "
                              "shape model (refit from scratch)", NumericalWarning,
                              stacklevel=3)
                self.model_.renormalise()
                return True
        return False

    def _finish(self, reason: str):
        self.stop_reason_ = reason
        return None

    # ------------------------------------------------------------ batch
    def run(self, probe, callback=None) -> ExplorationResult:
        """Propose, execute with ``probe``, observe, until a stop criterion holds.

        ``callback(explorer, record)`` is called after every touch (progress bars, metrics);
        a probe that raises is recorded as an ``error`` observation and the loop goes on.
        """
        while (action := self.propose()) is not None:
            try:
                obs = probe.execute(action)
            except Exception as err:  # a real probe may fail in any way: record, go on
                obs = Observation(status="error", message=f"{type(err).__name__}: {err}")
            record = self.observe(obs)
            if callback is not None:
                callback(self, record)
        return self.result()

    def result(self) -> ExplorationResult:
        """Summary so far."""
        planned = [r for r in self.records_ if r.plan_status != "naive"]
        last = self.last_proposal_
        return ExplorationResult(
            strategy=getattr(self.strategy, "name", type(self.strategy).__name__),
            touches=len(self.records_),
            contacts=int(sum(r.observation.n_contacts for r in self.records_)),
            converged=self.stop_reason_ == "converged",
            stop_reason=self.stop_reason_ or "running",
            max_variance=float(last.max_variance) if last is not None else float("nan"),
            time_plan_s=float(np.mean([r.time_plan_s for r in planned])) if planned else 0.0,
            time_update_s=float(np.mean([r.time_update_s for r in planned])) if planned
            else 0.0,
            n_points=self.model_.n_points_ if self.fitted else 0,
            records=tuple(self.records_))

    def params_dict(self) -> dict:
        """Every parameter in use, JSON-able."""
        gp = self.model_.params_
        strategy_params = getattr(self.strategy, "atlas_params", None)
        return {"gp": gp.to_dict(), "stop": asdict(self.stop_), "explorer": asdict(self.params_),
                "strategy": getattr(self.strategy, "name", "custom"),
                "atlas": strategy_params.to_dict() if strategy_params is not None else None}
