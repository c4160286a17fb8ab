"""ORM models (SQLAlchemy 2.0, ``Mapped[...]``); API schemas live in :mod:`service.schemas`."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC timestamp on every backend (SQLite hands back naive values)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is not None and value.tzinfo is not None:
            value = value.astimezone(UTC)
        return value

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        return value


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class Demo(Base):
    """A demonstration object: the original mesh as uploaded, with its grasps."""

    __tablename__ = "demos"
    # AUTOINCREMENT on SQLite: the id of a deleted demo is never handed out again (results and
    # clients that kept an id must not see another object under it); PostgreSQL's sequence
    # never reuses one anyway
    __table_args__ = {"sqlite_autoincrement": True}

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    category: Mapped[str] = mapped_column(String(100), index=True)
    mesh_format: Mapped[str] = mapped_column(String(8))
    content_hash: Mapped[str] = mapped_column(String(64), unique=True)
    n_vertices: Mapped[int] = mapped_column(Integer)
    n_faces: Mapped[int] = mapped_column(Integer)
    n_grasps: Mapped[int] = mapped_column(Integer, default=0)
    watertight: Mapped[bool] = mapped_column(Boolean)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    grasps: Mapped[list[Grasp]] = relationship(
        back_populates="demo", cascade="all, delete-orphan", passive_deletes=True,
        order_by="Grasp.id",
    )
    features: Mapped[DemoFeatures | None] = relationship(
        back_populates="demo", cascade="all, delete-orphan", passive_deletes=True
    )
    mesh: Mapped[DemoMesh] = relationship(
        back_populates="demo", cascade="all, delete-orphan", passive_deletes=True
    )


class DemoMesh(Base):
    """The original mesh file of a demo, apart from the demo row.

    In SQLite a large blob in the row would make every listing walk its overflow pages; in its
    own table the demos table stays small and GET /demos fast.
    """

    __tablename__ = "demo_meshes"

    demo_id: Mapped[int] = mapped_column(
        ForeignKey("demos.id", ondelete="CASCADE"), primary_key=True
    )
    data: Mapped[bytes] = mapped_column(LargeBinary)

    demo: Mapped[Demo] = relationship(back_populates="mesh")


class Grasp(Base):
    """A demonstration grasp with its Ferrari-Canny qualities."""

    __tablename__ = "grasps"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    demo_id: Mapped[int] = mapped_column(ForeignKey("demos.id", ondelete="CASCADE"), index=True)
    label: Mapped[str] = mapped_column(String(100), default="")
    contacts: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    epsilon_l1: Mapped[float] = mapped_column(Float)
    epsilon_linf: Mapped[float | None] = mapped_column(Float, nullable=True)
    force_closure: Mapped[bool] = mapped_column(Boolean)
    gripper: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    """Set when the grasp was given as a gripper grasp (model, pose, width or joints,
    approach); ``contacts`` are then where it closes on the mesh."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    demo: Mapped[Demo] = relationship(back_populates="grasps")


class DemoFeatures(Base):
    """The per-demo cache: descriptor (float32 bytes), correspondence features (npz bytes) and
    the combined ranking's shape statistics and silhouettes (float32 bytes, migration 0006)."""

    __tablename__ = "demo_features"

    demo_id: Mapped[int] = mapped_column(
        ForeignKey("demos.id", ondelete="CASCADE"), primary_key=True
    )
    descriptor: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    descriptor_version: Mapped[str] = mapped_column(String(255), default="")
    features: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True, deferred=True)
    feature_version: Mapped[str] = mapped_column(String(255), default="")
    # the combined ranking's per-demo signals (graspcore.rerank.RetrievalFeatures), float32
    retrieval_stats: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    silhouettes: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    retrieval_version: Mapped[str] = mapped_column(String(255), default="", server_default="")
    computed_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    demo: Mapped[Demo] = relationship(back_populates="features")


class Adaptation(Base):
    """One POST /adapt: the options, status and the full result once it is done.

    The uploaded mesh is in :class:`AdaptationMesh`, written once with the row: status and
    progress updates never rewrite it. ``mesh_size`` (its bytes) and ``client`` (the address of
    an anonymous uploader, None with an API key) are what the storage caps count.
    ``demo_hash`` and ``demo_name`` keep which demo version the result used even after that
    demo is deleted (``demo_id`` is then NULL).
    """

    __tablename__ = "adaptations"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    status: Mapped[str] = mapped_column(String(16), index=True)
    mesh_format: Mapped[str] = mapped_column(String(8))
    content_hash: Mapped[str] = mapped_column(String(64), default="")
    mesh_size: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    client: Mapped[str | None] = mapped_column(String(64), nullable=True, index=True)
    demo_hash: Mapped[str | None] = mapped_column(String(64), nullable=True)
    demo_name: Mapped[str | None] = mapped_column(String(200), nullable=True)
    options: Mapped[dict[str, Any]] = mapped_column(JSON)
    success: Mapped[bool | None] = mapped_column(Boolean, nullable=True)
    demo_id: Mapped[int | None] = mapped_column(
        ForeignKey("demos.id", ondelete="SET NULL"), nullable=True
    )
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    seconds: Mapped[float | None] = mapped_column(Float, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    # set by distributed workers (service.jobs.broker): deliveries so far, latest stage/progress
    attempts: Mapped[int] = mapped_column(Integer, default=0, server_default="0")
    stage: Mapped[str | None] = mapped_column(String(32), nullable=True)
    progress: Mapped[float | None] = mapped_column(Float, nullable=True)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    # the API process running an in-process pool job ("host:pid:start"); None for a broker's
    owner: Mapped[str | None] = mapped_column(String(128), nullable=True)
    # the job kind: "adapt" (POST /adapt) or "simulate" (POST /simulate, options a
    # service.jobs.requests.SimulateRequest); the simulation's filmstrip PNG when one was rendered
    kind: Mapped[str] = mapped_column(String(16), default="adapt", server_default="adapt")
    filmstrip_png: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True,
                                                        deferred=True)

    mesh: Mapped[AdaptationMesh] = relationship(
        back_populates="adaptation", cascade="all, delete-orphan", passive_deletes=True,
        lazy="raise_on_sql",
    )


class StoredDecomposition(Base):
    """A convex decomposition for simulation, keyed by (mesh content hash, parameter key).

    ``parts`` is :func:`graspcore.simulation.objects.decomposition_bytes` (npz). Computed once per
    mesh and :meth:`graspcore.simulation.DecompositionParams.key`, then read by every job.
    """

    __tablename__ = "decompositions"
    __table_args__ = (UniqueConstraint("mesh_hash", "params_key",
                                       name="uq_decompositions_mesh_hash_params_key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    mesh_hash: Mapped[str] = mapped_column(String(64))
    params_key: Mapped[str] = mapped_column(String(64))
    method: Mapped[str] = mapped_column(String(16))
    n_parts: Mapped[int] = mapped_column(Integer)
    single_hull: Mapped[bool] = mapped_column(Boolean)
    parts: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)
    seconds: Mapped[float] = mapped_column(Float, default=0.0)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class AdaptationMesh(Base):
    """The uploaded mesh of an adaptation, written once when the job is created."""

    __tablename__ = "adaptation_meshes"

    adaptation_id: Mapped[str] = mapped_column(
        ForeignKey("adaptations.id", ondelete="CASCADE"), primary_key=True
    )
    data: Mapped[bytes] = mapped_column(LargeBinary)

    adaptation: Mapped[Adaptation] = relationship(back_populates="mesh")


class ServiceState(Base):
    """Key-value facts about this database (e.g. when it was seeded)."""

    __tablename__ = "service_state"

    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(Text)
