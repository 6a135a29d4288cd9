"""live sessions fed by ROS 2 topics

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-22 10:05:00.000000
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade():
    with op.batch_alter_table("live_sessions", schema=None) as batch_op:
        # The pose and wrench keys of a session fed through Zenoh's ROS 2 bridge; null
        # for every session before this revision, whose rigs send sample rows.
        batch_op.add_column(sa.Column("ros", sa.JSON(), nullable=True))


def downgrade():
    with op.batch_alter_table("live_sessions", schema=None) as batch_op:
        batch_op.drop_column("ros")
