"""Adaptation meshes in their own table, storage accounting, demo versions, no id reuse.

* ``adaptation_meshes(adaptation_id, data)``: the uploaded mesh of an adaptation, written once;
  status and progress updates of ``adaptations`` never rewrite it.
* ``adaptations.mesh_size`` and ``client``: what the anonymous storage caps count
  (``GRASPDB_ANONYMOUS_ADAPT_BYTES``, ``GRASPDB_ANONYMOUS_ADAPT_BYTES_PER_CLIENT``).
* ``adaptations.demo_hash`` and ``demo_name``: the demo version a result used, kept when the
  demo is deleted (``demo_id`` becomes NULL).
* SQLite: ``demos`` is recreated with AUTOINCREMENT, so a deleted demo's id is never handed out
  again (PostgreSQL's sequence never reuses one; nothing to do there).

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-15 10:50:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | Sequence[str] | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "adaptation_meshes",
        sa.Column("adaptation_id", sa.String(length=32), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(["adaptation_id"], ["adaptations.id"], ondelete="CASCADE",
                                name=op.f("fk_adaptation_meshes_adaptation_id_adaptations")),
        sa.PrimaryKeyConstraint("adaptation_id", name=op.f("pk_adaptation_meshes")),
    )
    op.execute("INSERT INTO adaptation_meshes (adaptation_id, data) "
               "SELECT id, mesh_bytes FROM adaptations")
    with op.batch_alter_table("adaptations") as batch_op:
        batch_op.add_column(sa.Column("mesh_size", sa.Integer(), server_default="0",
                                      nullable=False))
        batch_op.add_column(sa.Column("client", sa.String(length=64), nullable=True))
        batch_op.add_column(sa.Column("demo_hash", sa.String(length=64), nullable=True))
        batch_op.add_column(sa.Column("demo_name", sa.String(length=200), nullable=True))
        batch_op.create_index(batch_op.f("ix_adaptations_client"), ["client"], unique=False)
        batch_op.drop_column("mesh_bytes")
    op.execute("UPDATE adaptations SET mesh_size = COALESCE((SELECT length(m.data) FROM "
               "adaptation_meshes m WHERE m.adaptation_id = adaptations.id), 0)")
    if op.get_bind().dialect.name == "sqlite":
        with op.batch_alter_table("demos", recreate="always",
                                  table_kwargs={"sqlite_autoincrement": True}):
            pass


def downgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        with op.batch_alter_table("demos", recreate="always",
                                  table_kwargs={"sqlite_autoincrement": False}):
            pass
    with op.batch_alter_table("adaptations") as batch_op:
        batch_op.add_column(sa.Column("mesh_bytes", sa.LargeBinary(), nullable=True))
    op.execute("UPDATE adaptations SET mesh_bytes = (SELECT m.data FROM adaptation_meshes m "
               "WHERE m.adaptation_id = adaptations.id)")
    op.execute("DELETE FROM adaptations WHERE mesh_bytes IS NULL")
    with op.batch_alter_table("adaptations") as batch_op:
        batch_op.alter_column("mesh_bytes", existing_type=sa.LargeBinary(), nullable=False)
        batch_op.drop_index(batch_op.f("ix_adaptations_client"))
        batch_op.drop_column("demo_name")
        batch_op.drop_column("demo_hash")
        batch_op.drop_column("client")
        batch_op.drop_column("mesh_size")
    op.drop_table("adaptation_meshes")
