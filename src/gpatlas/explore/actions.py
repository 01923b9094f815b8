"""Tactile actions and what a probe reports back.

These are the plain values that cross the boundary between the planner/strategy side and a
probe (simulated or a real robot). Everything is in metres, in the frame of the initial cloud
(the robot's or the simulator's world frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gpatlas._validate import as_points

__all__ = ["Observation", "Poke", "Slide", "as_points"]


def _unit(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    norms = np.linalg.norm(v, axis=-1, keepdims=True)
    if not np.all(np.isfinite(v)) or np.any(norms < 1e-12):
        raise ValueError(f"{name} must be finite, non-zero directions")
    return v / norms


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

    def to_dict(self) -> dict:
        return {"kind": "poke", "target": self.target.tolist(),
                "direction": self.direction.tolist()}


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

    def to_dict(self) -> dict:
        return {"kind": "slide", "waypoints": self.waypoints.tolist(),
                "directions": self.directions.tolist()}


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
        Measured contact normals (outward), when the sensor gives them.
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
                raise ValueError("Observation.contact_normals must match contacts in shape")
        if self.status not in self.STATUSES:
            raise ValueError(f"Observation.status must be one of {self.STATUSES}, "
                             f"got {self.status!r}")
        object.__setattr__(self, "contacts", contacts)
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
        }

    @classmethod
    def from_dict(cls, d: dict) -> Observation:
        return cls(contacts=d.get("contacts", []), free_space=d.get("free_space", []),
                   free_space_clearance=d.get("free_space_clearance", []),
                   contact_normals=d.get("contact_normals"),
                   status=d.get("status", "contact"), message=d.get("message", ""))
