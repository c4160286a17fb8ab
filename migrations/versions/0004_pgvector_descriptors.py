"""pgvector descriptors (HNSW) on PostgreSQL; job bookkeeping columns for distributed workers.

``adaptations`` gains ``attempts``, ``stage``, ``progress`` and ``started_at``, written by
``graspdb worker`` processes (:mod:`service.jobs.broker`) so any API node can report a job.

On SQLite, and on a PostgreSQL server without the ``vector`` extension, this revision changes
nothing and the service keeps its exact in-memory index. See :mod:`service.storage.pgvector`.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-13 20:30:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from service.storage import pgvector as vector_index

revision: str = '0004'
down_revision: str | Sequence[str] | None = '0003'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Add the embedding column, its trigger and HNSW index where pgvector is available."""
    with op.batch_alter_table("adaptations") as batch_op:
        batch_op.add_column(sa.Column("attempts", sa.Integer(), server_default="0",
                                      nullable=False))
        batch_op.add_column(sa.Column("stage", sa.String(length=32), nullable=True))
        batch_op.add_column(sa.Column("progress", sa.Float(), nullable=True))
        batch_op.add_column(sa.Column("started_at", sa.DateTime(timezone=True), nullable=True))
    bind = op.get_bind()
    if bind.dialect.name == "postgresql" and not vector_index.install(bind):
        import logging

        logging.getLogger("alembic").warning(
            "pgvector is not installed on this PostgreSQL server: descriptors stay in memory")


def downgrade() -> None:
    vector_index.uninstall(op.get_bind())
    with op.batch_alter_table("adaptations") as batch_op:
        for name in ("started_at", "progress", "stage", "attempts"):
            batch_op.drop_column(name)
