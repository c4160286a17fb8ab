"""The catalog of stored demos, between the routes (and CLI, jobs, views) and the repository.

* :func:`rank`: the stored demos nearest to a descriptor, with their names;
* :func:`load_demo`, :func:`load_candidates`: the one loader of stored demos as frozen
  :mod:`records <service.catalog.records>` (mesh bytes, grasps, cached features);
* :func:`store_demo`, :func:`store_grasp`, :func:`delete_demo`: writes, each in one
  transaction, that keep the descriptor index in step;
* :func:`refresh_stale`: recompute caches whose version differs from graspcore's.

Every function takes the database (and the index where it needs one) explicitly and opens its
own transaction; none runs CPU work itself (callers pass a ``compute`` function where needed).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.catalog.features import descriptor_version, feature_version, retrieval_version
from service.catalog.index import VectorIndex
from service.catalog.records import Ranked, StoredCandidate, StoredDemo, StoredGrasp
from service.problems import Problem
from service.schemas import CandidatePublic, DemoPublic, GraspPublic
from service.storage import repository as repo
from service.storage.db import Database
from service.storage.models import Demo


def not_found(demo_id: int) -> Problem:
    return Problem("not-found", f"no demo with id {demo_id}")


def duplicate(existing: Demo) -> Problem:
    """The 409 problem naming the stored demo an upload duplicates."""
    return Problem(
        "demo-duplicate",
        f"this mesh is already stored as demo {existing.id} ({existing.name!r}, "
        f"category {existing.category!r})",
        existing={"id": existing.id, "name": existing.name, "category": existing.category,
                  "href": f"/demos/{existing.id}"},
    )


# -- reading ----------------------------------------------------------------------------------
def rank(db: Database, index: VectorIndex, vector: bytes, k: int, category: str | None = None
         ) -> list[CandidatePublic]:
    """The ``k`` stored demos nearest to ``vector`` (optionally of one category), named."""
    index.sync()  # demos another process stored are candidates too
    ranked = index.query(vector, k, category=category)
    if not ranked:
        return []
    with db.read_session() as s:
        rows = s.execute(select(Demo.id, Demo.name, Demo.category).where(
            Demo.id.in_([i for i, _ in ranked]))).all()
    info = {r.id: r for r in rows}
    out = [CandidatePublic(demo_id=i, name=info[i].name, category=info[i].category, distance=d)
           for i, d in ranked if i in info and (category is None or info[i].category == category)]
    return out[:k]


def _stored(s: Session, demo_id: int, feature_version: str | None) -> StoredDemo | None:
    demo = repo.get_demo(s, demo_id=demo_id)
    found = repo.demo_mesh(s, demo_id=demo_id)
    if demo is None or found is None:
        return None
    return StoredDemo(
        demo_id=demo.id, name=demo.name, category=demo.category,
        content_hash=demo.content_hash, mesh=bytes(found[0]), mesh_format=found[1],
        grasps=tuple(StoredGrasp(label=g.label, contacts=tuple(g.contacts), gripper=g.gripper)
                     for g in demo.grasps),
        features=None if feature_version is None else repo.demo_features_blob(
            s, demo_id=demo_id, version=feature_version))


def load_demo(db: Database, demo_id: int, *, session: Session | None = None) -> StoredDemo:
    """One stored demo with its mesh and grasps (404 ``not-found`` when there is none)."""
    if session is not None:
        stored = _stored(session, demo_id, None)
    else:
        with db.read_session() as s:
            stored = _stored(s, demo_id, None)
    if stored is None:
        raise not_found(demo_id)
    return stored


def load_candidates(db: Database, ranked: Sequence[Ranked], *, demo_samples: int
                    ) -> list[StoredCandidate]:
    """The ranked demos with their meshes, grasps and current features (one read
    transaction); demos deleted meanwhile are left out."""
    version = feature_version(demo_samples)
    out = []
    with db.read_session() as s:
        for r in ranked:
            stored = _stored(s, r.demo_id, version)
            if stored is None:
                continue  # deleted meanwhile
            out.append(StoredCandidate(demo=stored, distance=r.distance))
    return out


def public_demo(db: Database, demo_id: int) -> DemoPublic:
    with db.read_session() as s:
        stored = repo.get_demo(s, demo_id=demo_id)
        if stored is None:  # deleted in the instant since the commit
            raise not_found(demo_id)
        return repo.demo_public(stored)


def check_duplicate(db: Database, content_hash: str) -> None:
    """Raise the 409 ``demo-duplicate`` problem when a mesh of this hash is stored."""
    with db.read_session() as s:
        existing = repo.get_demo_by_hash(s, content_hash=content_hash)
        if existing is not None:
            raise duplicate(existing)


# -- writing ----------------------------------------------------------------------------------
def store_demo(db: Database, index: VectorIndex | None, *, name: str, category: str,
               data: bytes, fmt: str, prepared: dict[str, Any]) -> DemoPublic:
    """Commit a prepared demo (:func:`service.jobs.compute.prepare_demo`) in one transaction
    and index it (409 if its mesh is already stored)."""
    try:
        with db.write_session() as s:
            existing = repo.get_demo_by_hash(s, content_hash=prepared["content_hash"])
            if existing is not None:
                raise duplicate(existing)
            demo = repo.create_demo(s, name=name, category=category, mesh_format=fmt,
                                    mesh_bytes=data, prepared=prepared)
            demo_id = demo.id
    except IntegrityError:  # a concurrent upload of the same mesh won the race
        with db.read_session() as s:
            existing = repo.get_demo_by_hash(s, content_hash=prepared["content_hash"])
        if existing is None:
            raise
        raise duplicate(existing) from None
    if index is not None and prepared["descriptor"] is not None:
        index.add(demo_id, prepared["descriptor"], category)
    return public_demo(db, demo_id)


def store_grasp(db: Database, demo_id: int, prepared: dict[str, Any]) -> GraspPublic:
    """Add one prepared grasp to a stored demo and replace its features."""
    with db.write_session() as s:
        demo = repo.get_demo(s, demo_id=demo_id)
        if demo is None:  # deleted meanwhile
            raise not_found(demo_id)
        (grasp,) = repo.add_grasps(s, demo=demo, records=prepared["grasps"],
                                   features=prepared["features"],
                                   feature_version=prepared["feature_version"])
        return GraspPublic.model_validate(grasp)


def delete_demo(db: Database, index: VectorIndex | None, demo_id: int) -> None:
    """Delete a demo with its grasps and cache, and drop it from the index."""
    with db.write_session() as s:
        demo = repo.get_demo(s, demo_id=demo_id)
        if demo is None:
            raise not_found(demo_id)
        repo.delete_demo(s, demo=demo)
    if index is not None:
        index.remove(demo_id)


Recompute = Callable[..., dict[str, Any]]
"""``recompute(data=, fmt=, contacts=, retrieval_only=)``: a demo's fresh descriptor, features
and retrieval features (:func:`service.jobs.compute.refresh_features`, run where the caller
chooses)."""


def refresh_stale(db: Database, *, recompute: Recompute, demo_samples: int) -> int:
    """Recompute cached descriptors/features whose version differs from graspcore's.

    A demo whose descriptor and correspondence features are current but whose retrieval
    features (:func:`~service.catalog.features.retrieval_version`) are not, e.g. after
    migration 0006, gets only those recomputed (``recompute(..., retrieval_only=True)``).
    """
    dv, fv = descriptor_version(), feature_version(demo_samples)
    with db.read_session() as session:
        stale = repo.stale_demo_ids(session, descriptor_version=dv, feature_version=fv)
        retrieval = repo.stale_retrieval_ids(session, version=retrieval_version())
    full = set(stale)
    todo = sorted(full | set(retrieval))
    for demo_id in todo:
        try:
            demo = load_demo(db, demo_id)
        except Problem:
            continue  # deleted meanwhile
        contacts = [p for grasp in demo.contact_positions() for p in grasp]
        out = recompute(data=demo.mesh, fmt=demo.mesh_format, contacts=contacts,
                        retrieval_only=demo_id not in full)
        with db.write_session() as session:
            if session.get(Demo, demo_id) is not None:
                repo.set_features(session, demo_id=demo_id, **out)
    return len(todo)
