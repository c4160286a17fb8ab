"""Wider feature-cache version columns (graspcore's descriptor version is 82 characters).

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13 20:30:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | Sequence[str] | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("demo_features", schema=None) as batch_op:
        batch_op.alter_column("descriptor_version", existing_type=sa.String(length=64),
                              type_=sa.String(length=255), existing_nullable=False)
        batch_op.alter_column("feature_version", existing_type=sa.String(length=128),
                              type_=sa.String(length=255), existing_nullable=False)


def downgrade() -> None:
    """Narrow them again; longer versions are cut (they only mark the cache stale)."""
    op.execute("UPDATE demo_features SET descriptor_version = substr(descriptor_version, 1, 64),"
               " feature_version = substr(feature_version, 1, 128)")
    with op.batch_alter_table("demo_features", schema=None) as batch_op:
        batch_op.alter_column("descriptor_version", existing_type=sa.String(length=255),
                              type_=sa.String(length=64), existing_nullable=False)
        batch_op.alter_column("feature_version", existing_type=sa.String(length=255),
                              type_=sa.String(length=128), existing_nullable=False)
