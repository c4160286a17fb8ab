"""Simulation jobs (``adaptations.kind``, ``adaptations.filmstrip_png``) and the decomposition
cache (``decompositions``, unique on mesh content hash and parameter key) for issue #16.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-15 10:50:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | Sequence[str] | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("adaptations") as batch_op:
        batch_op.add_column(sa.Column("kind", sa.String(length=16), nullable=False,
                                      server_default="adapt"))
        batch_op.add_column(sa.Column("filmstrip_png", sa.LargeBinary(), nullable=True))
    op.create_table(
        "decompositions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("mesh_hash", sa.String(length=64), nullable=False),
        sa.Column("params_key", sa.String(length=64), nullable=False),
        sa.Column("method", sa.String(length=16), nullable=False),
        sa.Column("n_parts", sa.Integer(), nullable=False),
        sa.Column("single_hull", sa.Boolean(), nullable=False),
        sa.Column("parts", sa.LargeBinary(), nullable=False),
        sa.Column("seconds", sa.Float(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_decompositions")),
        sa.UniqueConstraint("mesh_hash", "params_key",
                            name="uq_decompositions_mesh_hash_params_key"),
    )


def downgrade() -> None:
    op.drop_table("decompositions")
    with op.batch_alter_table("adaptations") as batch_op:
        batch_op.drop_column("filmstrip_png")
        batch_op.drop_column("kind")
