"""Per-demo signals of the combined two-stage ranking (issue 20) on ``demo_features``.

``retrieval_stats`` holds :attr:`graspcore.shape_stats.ShapeStats.vector` (100 float32),
``silhouettes`` :attr:`graspcore.silhouette.Silhouettes.vector` (10 x 36 float32) and
``retrieval_version`` the version they were computed at
(:func:`service.catalog.features.retrieval_version`). Existing rows get an empty version, so the
service computes them at its next start (:func:`service.catalog.demos.refresh_stale`); the SH
descriptor, its pgvector column and the correspondence features are untouched.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-15 10:45:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | Sequence[str] | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("demo_features") as batch_op:
        batch_op.add_column(sa.Column("retrieval_stats", sa.LargeBinary(), nullable=True))
        batch_op.add_column(sa.Column("silhouettes", sa.LargeBinary(), nullable=True))
        batch_op.add_column(sa.Column("retrieval_version", sa.String(length=255),
                                      server_default="", nullable=False))


def downgrade() -> None:
    with op.batch_alter_table("demo_features") as batch_op:
        batch_op.drop_column("retrieval_version")
        batch_op.drop_column("silhouettes")
        batch_op.drop_column("retrieval_stats")
