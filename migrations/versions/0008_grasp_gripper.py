"""Demo grasps given as gripper grasps (``grasps.gripper``, issue #15).

A grasp stored from a gripper pose keeps the model, pose, width or joints and approach as JSON;
its contacts are where the gripper closes on the mesh. NULL for contact grasps (every older row).

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-15 11:00:00

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | Sequence[str] | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("grasps") as batch_op:
        batch_op.add_column(sa.Column("gripper", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("grasps") as batch_op:
        batch_op.drop_column("gripper")
