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
    op.create_table(
        "live_session_ros_keys",
        sa.Column("key", sa.String(length=200), nullable=False),
        sa.Column("session_id", sa.String(length=32), nullable=False),
        sa.ForeignKeyConstraint(["session_id"], ["live_sessions.id"],
                                name=op.f("fk_live_session_ros_keys_session_id_live_sessions"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("key", name=op.f("pk_live_session_ros_keys")),
    )
    with op.batch_alter_table("live_session_ros_keys", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_live_session_ros_keys_session_id"),
                              ["session_id"], unique=False)


def downgrade():
    with op.batch_alter_table("live_session_ros_keys", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_live_session_ros_keys_session_id"))
    op.drop_table("live_session_ros_keys")
    with op.batch_alter_table("live_sessions", schema=None) as batch_op:
        batch_op.drop_column("ros")
