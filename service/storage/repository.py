"""Database access: keyword-only functions that take the session (no commits here).

The caller owns the transaction: :meth:`service.storage.db.Database.write_session` commits on
success.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Integer, String, cast, delete, func, select, update
from sqlalchemy.orm import Session, selectinload, undefer

from service.jobs.status import FINISHED, UNFINISHED, JobStatus
from service.schemas import DemoPublic, DemosPublic, GraspPublic
from service.storage.models import (
    Adaptation,
    AdaptationMesh,
    Demo,
    DemoFeatures,
    DemoMesh,
    Grasp,
    ServiceState,
    StoredDecomposition,
)

_FEATURE_FLAGS = selectinload(Demo.features).load_only(
    DemoFeatures.descriptor_version, DemoFeatures.feature_version
)  # the blobs are not needed to say whether they are cached


def demo_public(demo: Demo) -> DemoPublic:
    """The API view of a demo (grasps and the feature-cache flags included)."""
    feats = demo.features
    return DemoPublic(
        id=demo.id, name=demo.name, category=demo.category, mesh_format=demo.mesh_format,
        content_hash=demo.content_hash, n_vertices=demo.n_vertices, n_faces=demo.n_faces,
        n_grasps=demo.n_grasps, watertight=demo.watertight, created_at=demo.created_at,
        descriptor_cached=bool(feats and feats.descriptor_version),
        features_cached=bool(feats and feats.feature_version),
        grasps=[GraspPublic.model_validate(g) for g in demo.grasps],
    )


def get_demo(session: Session, *, demo_id: int) -> Demo | None:
    return session.get(Demo, demo_id, options=[selectinload(Demo.grasps), _FEATURE_FLAGS])


def get_demo_by_hash(session: Session, *, content_hash: str) -> Demo | None:
    return session.scalars(select(Demo).where(Demo.content_hash == content_hash)).first()


def list_demos(
    session: Session, *, skip: int = 0, limit: int = 100, category: str | None = None
) -> tuple[Sequence[Demo], int]:
    """One page of demos (oldest first) and the number matching ``category``."""
    query = select(Demo)
    count_query = select(func.count()).select_from(Demo)
    if category is not None:
        query = query.where(Demo.category == category)
        count_query = count_query.where(Demo.category == category)
    count = session.scalar(count_query) or 0
    demos = session.scalars(
        query.order_by(Demo.id).offset(skip).limit(limit)
        .options(selectinload(Demo.grasps), _FEATURE_FLAGS)
    ).all()
    return demos, count


def list_demo_page(
    session: Session, *, skip: int = 0, limit: int = 100, category: str | None = None
) -> DemosPublic:
    """One page of demo summaries (no grasps), read with two plain queries (no ORM objects):
    the listing is the hot read path."""
    where = [] if category is None else [Demo.category == category]
    count = session.scalar(select(func.count()).select_from(Demo).where(*where)) or 0
    rows = session.execute(
        select(Demo.id, Demo.name, Demo.category, Demo.mesh_format, Demo.content_hash,
               Demo.n_vertices, Demo.n_faces, Demo.n_grasps, Demo.watertight, Demo.created_at,
               DemoFeatures.descriptor_version, DemoFeatures.feature_version)
        .outerjoin(DemoFeatures, DemoFeatures.demo_id == Demo.id)
        .where(*where).order_by(Demo.id).offset(skip).limit(limit)
    ).all()
    data = [
        {"id": r.id, "name": r.name, "category": r.category, "mesh_format": r.mesh_format,
         "content_hash": r.content_hash, "n_vertices": r.n_vertices, "n_faces": r.n_faces,
         "n_grasps": r.n_grasps, "watertight": r.watertight, "created_at": r.created_at,
         "descriptor_cached": bool(r.descriptor_version),
         "features_cached": bool(r.feature_version)}
        for r in rows
    ]
    return DemosPublic.model_validate({"data": data, "count": count})


def create_demo(
    session: Session, *, name: str, category: str, mesh_format: str, mesh_bytes: bytes,
    prepared: dict[str, Any],
) -> Demo:
    """Insert a demo with its grasps and feature cache (``prepared`` from
    :func:`service.jobs.compute.prepare_demo`)."""
    demo = Demo(
        name=name, category=category, mesh_format=mesh_format, mesh=DemoMesh(data=mesh_bytes),
        content_hash=prepared["content_hash"], n_vertices=prepared["n_vertices"],
        n_faces=prepared["n_faces"], watertight=prepared["watertight"],
        n_grasps=len(prepared["grasps"]),
    )
    demo.grasps = [Grasp(**g) for g in prepared["grasps"]]
    demo.features = DemoFeatures(
        descriptor=prepared["descriptor"], descriptor_version=prepared["descriptor_version"],
        features=prepared["features"], feature_version=prepared["feature_version"],
        retrieval_stats=prepared.get("retrieval_stats"),
        silhouettes=prepared.get("silhouettes"),
        retrieval_version=prepared.get("retrieval_version") or "",
    )
    session.add(demo)
    session.flush()
    bump_catalog(session)
    return demo


def add_grasps(
    session: Session, *, demo: Demo, records: list[dict[str, Any]], features: bytes | None,
    feature_version: str,
) -> list[Grasp]:
    """Add grasps to ``demo`` and replace its correspondence features (they sample contacts)."""
    grasps = [Grasp(demo_id=demo.id, **r) for r in records]
    session.add_all(grasps)
    demo.n_grasps = demo.n_grasps + len(grasps)
    set_features(session, demo_id=demo.id, features=features, feature_version=feature_version)
    session.flush()
    return grasps


def set_features(
    session: Session, *, demo_id: int, descriptor: bytes | None = None,
    descriptor_version: str | None = None, features: bytes | None = None,
    feature_version: str | None = None, retrieval_stats: bytes | None = None,
    silhouettes: bytes | None = None, retrieval_version: str | None = None,
) -> None:
    """Update the feature cache of a demo (only the parts given)."""
    row = session.get(DemoFeatures, demo_id)
    if row is None:
        row = DemoFeatures(demo_id=demo_id)
        session.add(row)
    if descriptor_version is not None:
        row.descriptor, row.descriptor_version = descriptor, descriptor_version
        bump_catalog(session)
    if feature_version is not None:
        row.features, row.feature_version = features, feature_version
    if retrieval_version is not None:
        row.retrieval_stats, row.silhouettes = retrieval_stats, silhouettes
        row.retrieval_version = retrieval_version
        bump_catalog(session)  # the processes' retrieval tables reload this demo
    row.computed_at = datetime.now(UTC)


def delete_demo(session: Session, *, demo: Demo) -> None:
    session.delete(demo)
    session.flush()
    bump_catalog(session)


CATALOG_KEY = "catalog_version"
"""service_state key counting changes of the stored descriptors (demo added, deleted,
descriptor recomputed): every process compares it with the one its in-memory index was built
at (:meth:`service.catalog.index.MemoryIndex.sync`), so demos added by another process, or by the
CLI, are found too."""


def bump_catalog(session: Session) -> None:
    """Count one change of the stored descriptors (in the caller's transaction)."""
    bumped = session.execute(
        update(ServiceState).where(ServiceState.key == CATALOG_KEY)
        .values(value=cast(cast(ServiceState.value, Integer) + 1, String))
        .execution_options(synchronize_session=False))
    if not getattr(bumped, "rowcount", 0):
        session.merge(ServiceState(key=CATALOG_KEY, value="1"))
    session.flush()


def catalog_version(session: Session) -> str:
    return get_state(session, key=CATALOG_KEY) or "0"


def descriptor_ids(session: Session, *, version: str) -> set[int]:
    """Ids of the demos whose stored descriptor is of ``version``."""
    return set(session.scalars(select(DemoFeatures.demo_id).where(
        DemoFeatures.descriptor_version == version, DemoFeatures.descriptor.is_not(None))))


def descriptors(session: Session, *, version: str, ids: Sequence[int] | None = None
                ) -> list[tuple[int, bytes, str]]:
    """(demo id, float32 descriptor bytes, category) of every demo (or of ``ids``) whose
    descriptor is of ``version``."""
    q = (select(DemoFeatures.demo_id, DemoFeatures.descriptor, Demo.category)
         .join(Demo, Demo.id == DemoFeatures.demo_id)
         .where(DemoFeatures.descriptor_version == version, DemoFeatures.descriptor.is_not(None)))
    if ids is not None:
        q = q.where(DemoFeatures.demo_id.in_(list(ids)))
    rows = session.execute(q).all()
    return [(int(i), bytes(b), str(c)) for i, b, c in rows if b is not None]


def stale_demo_ids(session: Session, *, descriptor_version: str, feature_version: str) -> list[int]:
    """Demos whose cached descriptor or features are missing or of another version."""
    q = (
        select(Demo.id).outerjoin(DemoFeatures)
        .where(
            (DemoFeatures.demo_id.is_(None))
            | (DemoFeatures.descriptor_version != descriptor_version)
            | (DemoFeatures.feature_version != feature_version)
        ).order_by(Demo.id)
    )
    return list(session.scalars(q).all())


def stale_retrieval_ids(session: Session, *, version: str) -> list[int]:
    """Demos whose retrieval features (statistics, silhouettes) are missing or of another
    version."""
    q = (select(Demo.id).outerjoin(DemoFeatures)
         .where((DemoFeatures.demo_id.is_(None))
                | (DemoFeatures.retrieval_version != version)
                | DemoFeatures.retrieval_stats.is_(None) | DemoFeatures.silhouettes.is_(None))
         .order_by(Demo.id))
    return list(session.scalars(q).all())


def retrieval_ids(session: Session, *, descriptor_version: str, retrieval_version: str
                  ) -> set[int]:
    """Ids of the demos whose descriptor and retrieval features are current."""
    return set(session.scalars(select(DemoFeatures.demo_id).where(
        DemoFeatures.descriptor_version == descriptor_version,
        DemoFeatures.retrieval_version == retrieval_version,
        DemoFeatures.descriptor.is_not(None), DemoFeatures.retrieval_stats.is_not(None),
        DemoFeatures.silhouettes.is_not(None))))


def retrieval_rows(session: Session, *, descriptor_version: str, retrieval_version: str,
                   ids: Sequence[int] | None = None
                   ) -> list[tuple[int, str, bytes, bytes, bytes]]:
    """(demo id, category, descriptor, stats, silhouettes bytes) of every demo (or of ``ids``)
    whose descriptor and retrieval features are current."""
    q = (select(DemoFeatures.demo_id, Demo.category, DemoFeatures.descriptor,
                DemoFeatures.retrieval_stats, DemoFeatures.silhouettes)
         .join(Demo, Demo.id == DemoFeatures.demo_id)
         .where(DemoFeatures.descriptor_version == descriptor_version,
                DemoFeatures.retrieval_version == retrieval_version,
                DemoFeatures.descriptor.is_not(None), DemoFeatures.retrieval_stats.is_not(None),
                DemoFeatures.silhouettes.is_not(None)))
    if ids is not None:
        q = q.where(DemoFeatures.demo_id.in_(list(ids)))
    return [(int(i), str(c), bytes(d), bytes(st), bytes(si))
            for i, c, d, st, si in session.execute(q).all()
            if d is not None and st is not None and si is not None]


def demo_mesh(session: Session, *, demo_id: int) -> tuple[bytes, str] | None:
    row = session.execute(
        select(DemoMesh.data, Demo.mesh_format).join(Demo, Demo.id == DemoMesh.demo_id)
        .where(Demo.id == demo_id)
    ).first()
    return (bytes(row[0]), row[1]) if row else None


def demo_features_blob(session: Session, *, demo_id: int, version: str) -> bytes | None:
    row = session.execute(
        select(DemoFeatures.features).where(
            DemoFeatures.demo_id == demo_id, DemoFeatures.feature_version == version
        )
    ).first()
    return bytes(row[0]) if row and row[0] is not None else None


def count_demos(session: Session) -> int:
    return session.scalar(select(func.count()).select_from(Demo)) or 0


def create_adaptation(session: Session, *, adaptation: Adaptation, mesh: bytes) -> Adaptation:
    """Store an adaptation row and its mesh (the one time the mesh is written)."""
    adaptation.mesh_size = len(mesh)
    session.add(adaptation)
    session.flush()
    session.add(AdaptationMesh(adaptation_id=adaptation.id, data=mesh))
    session.flush()
    return adaptation


def adaptation_mesh(session: Session, *, adaptation_id: str) -> bytes | None:
    """The uploaded mesh of an adaptation."""
    data = session.scalar(select(AdaptationMesh.data)
                          .where(AdaptationMesh.adaptation_id == adaptation_id))
    return None if data is None else bytes(data)


def anonymous_bytes(session: Session, *, client: str | None = None) -> int:
    """Bytes of stored anonymous adaptation meshes (of one client address when given)."""
    q = select(func.coalesce(func.sum(Adaptation.mesh_size), 0)).where(
        Adaptation.client.is_not(None))
    if client is not None:
        q = q.where(Adaptation.client == client)
    return int(session.scalar(q) or 0)


def prune_anonymous(session: Session, *, limit: int, incoming: int,
                    client: str | None = None) -> int:
    """Delete the oldest finished anonymous adaptations (of ``client`` when given) until
    ``incoming`` more bytes fit under ``limit``; returns the bytes still over (0: it fits).

    Queued and running adaptations are never deleted.
    """
    over = anonymous_bytes(session, client=client) + incoming - limit
    if over <= 0:
        return 0
    finished = Adaptation.status.in_(sorted(s.value for s in FINISHED))
    q = (select(Adaptation.id, Adaptation.mesh_size)
         .where(finished, Adaptation.client.is_not(None))
         .order_by(Adaptation.created_at, Adaptation.id))
    if client is not None:
        q = q.where(Adaptation.client == client)
    ids: list[str] = []
    for adaptation_id, size in session.execute(q):
        if over <= 0:
            break
        ids.append(adaptation_id)
        over -= int(size or 0)
    for start in range(0, len(ids), 500):
        session.execute(delete(Adaptation).where(Adaptation.id.in_(ids[start:start + 500])))
    return max(over, 0)


def prune_adaptations(session: Session, *, keep: int) -> int:
    """Delete the oldest finished adaptations beyond the newest ``keep``; returns how many.

    Queued and running adaptations are never deleted (their jobs still write to them).
    """
    finished = Adaptation.status.in_(sorted(s.value for s in FINISHED))
    count = session.scalar(select(func.count()).select_from(Adaptation).where(finished)) or 0
    excess = count - int(keep)
    if excess <= 0:
        return 0
    oldest = (select(Adaptation.id).where(finished)
              .order_by(Adaptation.created_at, Adaptation.id).limit(excess))
    ids = list(session.scalars(oldest))
    session.execute(delete(Adaptation).where(Adaptation.id.in_(ids)))
    return len(ids)


def get_adaptation(session: Session, *, adaptation_id: str) -> Adaptation | None:
    return session.get(Adaptation, adaptation_id)


def get_state(session: Session, *, key: str) -> str | None:
    row = session.get(ServiceState, key)
    return row.value if row else None


def set_state(session: Session, *, key: str, value: str) -> None:
    row = session.get(ServiceState, key)
    if row is None:
        session.add(ServiceState(key=key, value=value))
    else:
        row.value = value


def interrupt_unfinished(session: Session, *, error: dict[str, Any],
                         is_gone: Callable[[str | None], bool] = lambda owner: True) -> int:
    """Mark adaptations left queued or running by a stopped process as errors.

    Only rows whose ``owner`` ``is_gone`` (see :func:`service.jobs.process.is_gone`): the jobs of a
    live sibling process (``graspdb serve --workers N``) are left to it.
    """
    rows = session.scalars(select(Adaptation).where(
        Adaptation.status.in_(sorted(s.value for s in UNFINISHED))))
    n = 0
    for row in rows:
        if not is_gone(row.owner):
            continue
        row.status, row.success, row.error = JobStatus.ERROR.value, False, error
        row.finished_at = datetime.now(UTC)
        n += 1
    return n


def get_decomposition(session: Session, *, mesh_hash: str, params_key: str
                      ) -> StoredDecomposition | None:
    """The stored decomposition of a mesh under a parameter key (its parts loaded)."""
    return session.execute(
        select(StoredDecomposition).options(undefer(StoredDecomposition.parts))
        .where(StoredDecomposition.mesh_hash == mesh_hash,
               StoredDecomposition.params_key == params_key)
    ).scalar_one_or_none()


def add_decomposition(session: Session, *, row: StoredDecomposition) -> None:
    session.add(row)
    session.flush()


def count_decompositions(session: Session, *, mesh_hash: str | None = None) -> int:
    q = select(func.count()).select_from(StoredDecomposition)
    if mesh_hash is not None:
        q = q.where(StoredDecomposition.mesh_hash == mesh_hash)
    return int(session.execute(q).scalar_one())


def adaptation_filmstrip(session: Session, *, adaptation_id: str) -> bytes | None:
    data = session.execute(
        select(Adaptation.filmstrip_png).where(Adaptation.id == adaptation_id)).scalar()
    return None if data is None else bytes(data)
