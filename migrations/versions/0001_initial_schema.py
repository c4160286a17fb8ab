"""Initial schema: demos, grasps, the per-demo feature cache, adaptations, service state.

Revision ID: 0001
Revises:
Create Date: 2026-12-13 19:35:09.164004

"""
from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

# revision identifiers, used by Alembic.
revision: str = '0001'
down_revision: str | Sequence[str] | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    """Upgrade schema."""
    op.create_table('demos',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=200), nullable=False),
    sa.Column('category', sa.String(length=100), nullable=False),
    sa.Column('mesh_format', sa.String(length=8), nullable=False),
    sa.Column('mesh_bytes', sa.LargeBinary(), nullable=False),
    sa.Column('content_hash', sa.String(length=64), nullable=False),
    sa.Column('n_vertices', sa.Integer(), nullable=False),
    sa.Column('n_faces', sa.Integer(), nullable=False),
    sa.Column('n_grasps', sa.Integer(), nullable=False),
    sa.Column('watertight', sa.Boolean(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_demos')),
    sa.UniqueConstraint('content_hash', name=op.f('uq_demos_content_hash'))
    )
    with op.batch_alter_table('demos', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_demos_category'), ['category'], unique=False)

    op.create_table('service_state',
    sa.Column('key', sa.String(length=64), nullable=False),
    sa.Column('value', sa.Text(), nullable=False),
    sa.PrimaryKeyConstraint('key', name=op.f('pk_service_state'))
    )
    op.create_table('adaptations',
    sa.Column('id', sa.String(length=32), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('mesh_format', sa.String(length=8), nullable=False),
    sa.Column('mesh_bytes', sa.LargeBinary(), nullable=False),
    sa.Column('content_hash', sa.String(length=64), nullable=False),
    sa.Column('options', sa.JSON(), nullable=False),
    sa.Column('success', sa.Boolean(), nullable=True),
    sa.Column('demo_id', sa.Integer(), nullable=True),
    sa.Column('result', sa.JSON(), nullable=True),
    sa.Column('error', sa.JSON(), nullable=True),
    sa.Column('seconds', sa.Float(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.ForeignKeyConstraint(['demo_id'], ['demos.id'],
        name=op.f('fk_adaptations_demo_id_demos'), ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_adaptations'))
    )
    with op.batch_alter_table('adaptations', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_adaptations_status'), ['status'], unique=False)

    op.create_table('demo_features',
    sa.Column('demo_id', sa.Integer(), nullable=False),
    sa.Column('descriptor', sa.LargeBinary(), nullable=True),
    sa.Column('descriptor_version', sa.String(length=64), nullable=False),
    sa.Column('features', sa.LargeBinary(), nullable=True),
    sa.Column('feature_version', sa.String(length=128), nullable=False),
    sa.Column('computed_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['demo_id'], ['demos.id'],
        name=op.f('fk_demo_features_demo_id_demos'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('demo_id', name=op.f('pk_demo_features'))
    )
    op.create_table('grasps',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('demo_id', sa.Integer(), nullable=False),
    sa.Column('label', sa.String(length=100), nullable=False),
    sa.Column('contacts', sa.JSON(), nullable=False),
    sa.Column('epsilon_l1', sa.Float(), nullable=False),
    sa.Column('epsilon_linf', sa.Float(), nullable=True),
    sa.Column('force_closure', sa.Boolean(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['demo_id'], ['demos.id'],
        name=op.f('fk_grasps_demo_id_demos'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_grasps'))
    )
    with op.batch_alter_table('grasps', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_grasps_demo_id'), ['demo_id'], unique=False)



def downgrade() -> None:
    """Downgrade schema."""
    with op.batch_alter_table('grasps', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_grasps_demo_id'))

    op.drop_table('grasps')
    op.drop_table('demo_features')
    with op.batch_alter_table('adaptations', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_adaptations_status'))

    op.drop_table('adaptations')
    op.drop_table('service_state')
    with op.batch_alter_table('demos', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_demos_category'))

    op.drop_table('demos')
