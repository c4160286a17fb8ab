"""Demo meshes in their own table (demo_meshes), so that listing demos never reads the blobs.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13 20:15:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | Sequence[str] | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Move demos.mesh_bytes into demo_meshes(demo_id, data), keeping every mesh."""
    op.create_table(
        "demo_meshes",
        sa.Column("demo_id", sa.Integer(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(["demo_id"], ["demos.id"],
                                name=op.f("fk_demo_meshes_demo_id_demos"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("demo_id", name=op.f("pk_demo_meshes")),
    )
    op.execute("INSERT INTO demo_meshes (demo_id, data) SELECT id, mesh_bytes FROM demos")
    with op.batch_alter_table("demos", schema=None) as batch_op:
        batch_op.drop_column("mesh_bytes")


def downgrade() -> None:
    """Put the meshes back into demos.mesh_bytes."""
    with op.batch_alter_table("demos", schema=None) as batch_op:
        batch_op.add_column(sa.Column("mesh_bytes", sa.LargeBinary(), nullable=True))
    op.execute("UPDATE demos SET mesh_bytes = "
               "(SELECT data FROM demo_meshes WHERE demo_meshes.demo_id = demos.id)")
    with op.batch_alter_table("demos", schema=None) as batch_op:
        batch_op.alter_column("mesh_bytes", existing_type=sa.LargeBinary(), nullable=False)
    op.drop_table("demo_meshes")
