"""Which process runs an in-process adaptation job (``adaptations.owner``).

With ``graspdb serve --workers N`` several processes share one database; at start-up each marks
as interrupted only the unfinished jobs of processes that are gone (``owner`` names the host,
pid and process start time), not those its live siblings are running. Rows without an owner
(older rows, and jobs of distributed workers) keep the earlier rules.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-13 22:40:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | Sequence[str] | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("adaptations") as batch_op:
        batch_op.add_column(sa.Column("owner", sa.String(length=128), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("adaptations") as batch_op:
        batch_op.drop_column("owner")
