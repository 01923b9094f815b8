"""Tactile actions, what a probe reports back, and the ``Probe`` protocol.

These are the plain values that cross the boundary between the planner/strategy side and a
probe (simulated or a real robot). Everything is in metres, in the frame of the initial cloud
(the robot's or the simulator's world frame). ``docs/robot.md`` explains how a robot driver
executes them.

The :class:`Probe` protocol lives here (not in ``gpatlas.sim``) because the explorer is what
uses probes; the simulated probes and a user's robot driver implement it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from gpatlas._validate import as_points
from gpatlas.geometry import distance_to_polyline

__all__ = ["Observation", "Poke", "Probe", "Slide", "action_from_dict", "approach_directions",
           "prediction_error_m"]


#: Directions whose norm is this close to 1 are kept as given, so that normalising is
#: idempotent and ``from_dict(to_dict())`` is exact (v / |v| can move a unit vector by an ulp).
_UNIT_TOL = 8 * np.finfo(float).eps


def _unit(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    norms = np.linalg.norm(v, axis=-1, keepdims=True)
    if not np.all(np.isfinite(v)) or np.any(norms < 1e-12):
        raise ValueError(f"{name} must be finite, non-zero directions")
    return np.where(np.abs(norms - 1.0) <= _UNIT_TOL, v, v / norms)


@dataclass(frozen=True)
class Poke:
    """Approach ``target`` along ``direction`` until contact.

    Parameters
    ----------
    target : (3,) float
        The point on the predicted surface to touch, metres.
    direction : (3,) float
        Unit approach direction, pointing *into* the object (the negative predicted normal).
    """

    target: np.ndarray
    direction: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "target", as_points(self.target, "Poke.target")[0])
        object.__setattr__(self, "direction", _unit(self.direction, "Poke.direction").reshape(3))

    @property
    def kind(self) -> str:
        return "poke"

    @property
    def path(self) -> np.ndarray:
        """(1, 3): where the plan puts the surface (the target)."""
        return self.target[None, :]

    def to_dict(self) -> dict:
        return {"kind": "poke", "target": self.target.tolist(),
                "direction": self.direction.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Poke:
        """Inverse of :meth:`to_dict` (exact: JSON floats round-trip float64)."""
        return cls(target=d["target"], direction=d["direction"])


@dataclass(frozen=True)
class Slide:
    """Slide along the surface through ``waypoints``, pressing along ``directions``.

    Parameters
    ----------
    waypoints : (k, 3) float
        Points on the predicted surface, root first, metres.
    directions : (k, 3) float
        Unit approach (pressing) directions at each waypoint, pointing into the object.
    """

    waypoints: np.ndarray
    directions: np.ndarray

    def __post_init__(self):
        wp = as_points(self.waypoints, "Slide.waypoints", allow_empty=False)
        d = _unit(as_points(self.directions, "Slide.directions", allow_empty=False),
                  "Slide.directions")
        if wp.shape != d.shape:
            raise ValueError(
                f"Slide.waypoints {wp.shape} and Slide.directions {d.shape} must match")
        object.__setattr__(self, "waypoints", wp)
        object.__setattr__(self, "directions", d)

    @property
    def kind(self) -> str:
        return "slide"

    @property
    def path(self) -> np.ndarray:
        """(k, 3): where the plan puts the surface (the waypoints, a polyline)."""
        return self.waypoints

    def to_dict(self) -> dict:
        return {"kind": "slide", "waypoints": self.waypoints.tolist(),
                "directions": self.directions.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Slide:
        """Inverse of :meth:`to_dict`."""
        return cls(waypoints=d["waypoints"], directions=d["directions"])


def action_from_dict(d: dict) -> Poke | Slide:
    """A :class:`Poke` or :class:`Slide` from its ``to_dict()`` form (``ValueError`` if the
    ``kind`` is unknown)."""
    kinds = {"poke": Poke, "slide": Slide}
    kind = d.get("kind") if isinstance(d, dict) else None
    if kind not in kinds:
        raise ValueError(f"action kind must be 'poke' or 'slide', got {kind!r}")
    return kinds[kind].from_dict(d)


@dataclass(frozen=True)
class Observation:
    """What a probe felt while executing one action.

    Parameters
    ----------
    contacts : (k, 3) float
        Surface points felt (label 0), metres. Empty when nothing was touched.
    free_space : (j, 3) float
        Points the probe passed through without contact, metres.
    free_space_clearance : (j,) float
        For each free-space point, the distance the probe travelled from it until it stopped
        (at contact or at the end of its travel). This is what a robot knows; the true
        distance to the surface is never used. ``inf`` is not allowed: use the travel length.
    contact_normals : (k, 3) float, optional
        Measured contact normals (outward), when the sensor gives them: a force sensor's force
        direction, or the mesh normal from a simulated probe. Made unit length; a zero or
        non-finite normal is refused.
    contact_forces : (k,) float, optional
        Measured contact force magnitudes (newtons, >= 0), when the sensor gives them. They
        are logged with the observation; the shape model does not use them.
    status : str
        ``"contact"``, ``"no_contact"``, ``"infeasible"`` (the action could not be executed,
        e.g. an obstruction) or ``"error"`` (the probe failed).
    message : str
        Free text for logs.
    """

    contacts: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    free_space: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    free_space_clearance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_normals: np.ndarray | None = None
    status: str = "contact"
    message: str = ""
    contact_forces: np.ndarray | None = None

    STATUSES = ("contact", "no_contact", "infeasible", "error")

    def __post_init__(self):
        contacts = as_points(self.contacts, "Observation.contacts")
        free = as_points(self.free_space, "Observation.free_space")
        clearance = np.asarray(self.free_space_clearance, dtype=float).reshape(-1)
        if clearance.shape[0] != free.shape[0]:
            raise ValueError(
                f"Observation.free_space_clearance has {clearance.shape[0]} values for "
                f"{free.shape[0]} free-space points")
        if not np.all(np.isfinite(clearance)) or np.any(clearance < 0):
            raise ValueError("Observation.free_space_clearance must be finite and >= 0")
        normals = self.contact_normals
        if normals is not None:
            normals = as_points(normals, "Observation.contact_normals")
            if normals.shape != contacts.shape:
                raise ValueError(f"Observation.contact_normals {normals.shape} must match "
                                 f"contacts {contacts.shape} in shape")
            if normals.shape[0]:  # directions: made unit (as Poke.direction), never zero
                normals = _unit(normals, "Observation.contact_normals")
        forces = self.contact_forces
        if forces is not None:
            forces = np.asarray(forces, dtype=float).reshape(-1)
            if forces.shape[0] != contacts.shape[0]:
                raise ValueError(f"Observation.contact_forces has {forces.shape[0]} values for "
                                 f"{contacts.shape[0]} contacts")
            if not np.all(np.isfinite(forces)) or np.any(forces < 0):
                raise ValueError("Observation.contact_forces must be finite and >= 0")
        if self.status not in self.STATUSES:
            raise ValueError(f"Observation.status must be one of {self.STATUSES}, "
                             f"got {self.status!r}")
        if self.status in ("no_contact", "infeasible", "error") and contacts.shape[0]:
            raise ValueError(f"Observation.status {self.status!r} with {contacts.shape[0]} "
                             "contact(s): report contacts with status 'contact'")
        if not isinstance(self.message, str):
            raise ValueError(f"Observation.message must be a str, got {self.message!r}")
        object.__setattr__(self, "contacts", contacts)
        object.__setattr__(self, "contact_forces", forces)
        object.__setattr__(self, "free_space", free)
        object.__setattr__(self, "free_space_clearance", clearance)
        object.__setattr__(self, "contact_normals", normals)

    @property
    def n_contacts(self) -> int:
        return int(self.contacts.shape[0])

    def to_dict(self) -> dict:
        return {
            "contacts": self.contacts.tolist(),
            "free_space": self.free_space.tolist(),
            "free_space_clearance": self.free_space_clearance.tolist(),
            "contact_normals": None if self.contact_normals is None
            else self.contact_normals.tolist(),
            "status": self.status,
            "message": self.message,
            "contact_forces": None if self.contact_forces is None
            else self.contact_forces.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Observation:
        """Inverse of :meth:`to_dict` (exact)."""
        return cls(contacts=d.get("contacts", []), free_space=d.get("free_space", []),
                   free_space_clearance=d.get("free_space_clearance", []),
                   contact_normals=d.get("contact_normals"),
                   status=d.get("status", "contact"), message=d.get("message", ""),
                   contact_forces=d.get("contact_forces"))

    @classmethod
    def failed(cls, status: str, message: str) -> Observation:
        """An observation without contact: ``"no_contact"``, ``"infeasible"`` (the robot could
        not execute the action) or ``"error"`` (the robot or sensor failed)."""
        if status not in ("no_contact", "infeasible", "error"):
            raise ValueError(f"Observation.failed status must be 'no_contact', 'infeasible' or "
                             f"'error', got {status!r}")
        return cls(status=status, message=message)


def prediction_error_m(action: Poke | Slide, observation: Observation) -> float | None:
    """How far the surface was from where the plan put it: the largest distance from a
    contact to the action's planned path (:attr:`Poke.path`, :attr:`Slide.path`), which the
    planner placed on the predicted surface. Each contact lies on its approach line through
    the path, so for a poke this is the error of the predicted surface along the approach.

    None when nothing was touched: the probe passed where the model had surface (or the
    action was not executed), so the prediction is not confirmed. A slide's lines that found
    no contact are not counted (the observation does not say which lines they were).

    Returns
    -------
    float (metres) or None
    """
    if observation.n_contacts == 0:
        return None
    return float(np.max(distance_to_polyline(observation.contacts, action.path)))


def approach_directions(action: Poke | Slide, contacts) -> np.ndarray:
    """The direction the probe moved in when it made each contact: a poke's direction, or
    the direction of the slide's waypoint nearest to the contact.

    Parameters
    ----------
    action : Poke or Slide
    contacts : (k, 3) float, metres

    Returns
    -------
    (k, 3) float : unit vectors, pointing into the object.
    """
    contacts = as_points(contacts, "contacts")
    if isinstance(action, Poke):
        return np.repeat(action.direction[None, :], len(contacts), axis=0)
    distance = np.linalg.norm(contacts[:, None, :] - action.waypoints[None, :, :], axis=2)
    return action.directions[np.argmin(distance, axis=1)]


@runtime_checkable
class Probe(Protocol):
    """Anything that executes tactile actions: a simulated probe or a robot driver.

    ``execute`` takes a :class:`Poke` or :class:`Slide` (metres, robot frame) and returns an
    :class:`Observation`. It may raise: ``Explorer.run`` records the exception as an
    ``"error"`` observation and goes on. ``isinstance(obj, Probe)`` checks the attributes.
    """

    name: str

    def execute(self, action: Poke | Slide) -> Observation:
        """Execute one action and report what was felt."""
        ...
