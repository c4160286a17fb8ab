"""What the catalog hands over: frozen records of stored demos (plain data, picklable).

They cross the process boundary to the worker pool and to Celery workers, so they hold bytes,
strings and numbers only, never ORM objects or sessions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class StoredGrasp:
    """A stored grasp as grasp JSON (``label``, ``contacts``; ``gripper`` when it was given as
    a gripper grasp: model, pose, width or joints, approach)."""

    label: str
    contacts: tuple[dict[str, Any], ...]
    gripper: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return {"label": self.label, "contacts": list(self.contacts)}


@dataclass(frozen=True)
class StoredDemo:
    """One stored demo with its mesh bytes and grasps (and, when asked for, cached features)."""

    demo_id: int
    name: str
    category: str
    content_hash: str
    mesh: bytes
    mesh_format: str
    grasps: tuple[StoredGrasp, ...]
    features: bytes | None = None
    """The correspondence features (npz bytes) of the requested version; None when stale."""

    def grasps_json(self) -> list[dict[str, Any]]:
        return [g.to_json() for g in self.grasps]

    def contact_positions(self) -> list[list[list[float]]]:
        """Each grasp's contact positions (features must sample every contact's vertex)."""
        return [[c["position"] for c in g.contacts] for g in self.grasps]


@dataclass(frozen=True)
class StoredCandidate:
    """A stored demo ranked for an adaptation: the demo and its descriptor distance."""

    demo: StoredDemo
    distance: float


@dataclass(frozen=True)
class Ranked:
    """One ranking entry: a demo id and its descriptor distance (0 for a demo asked for)."""

    demo_id: int
    distance: float = 0.0
