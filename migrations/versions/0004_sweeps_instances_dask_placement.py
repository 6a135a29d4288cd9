"""sweeps, service instances, where a job computes

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-14 05:14:46.068785
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade():
    op.create_table(
        "instances",
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("api_url", sa.String(length=500), nullable=False),
        sa.Column("endpoints", sa.JSON(), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("name", name=op.f("pk_instances")),
    )
    op.create_table(
        "sweeps",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("job_id", sa.String(length=32), nullable=False),
        sa.Column("params", sa.JSON(), nullable=False),
        sa.Column("grid", sa.JSON(), nullable=False),
        sa.Column("extraction_ids", sa.JSON(), nullable=False),
        sa.Column("rows", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["job_id"], ["jobs.id"], name=op.f("fk_sweeps_job_id_jobs")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sweeps")),
        sa.UniqueConstraint("job_id", name=op.f("uq_sweeps_job_id")),
    )
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        # Every job before this revision built a library.
        batch_op.add_column(sa.Column("kind", sa.String(length=16), nullable=False,
                                      server_default="library"))
        batch_op.add_column(sa.Column("grid", sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column("sweep_id", sa.String(length=32), nullable=True))
        batch_op.add_column(sa.Column("node", sa.String(length=200), nullable=True))
    with op.batch_alter_table("live_sessions", schema=None) as batch_op:
        batch_op.add_column(sa.Column("instance", sa.String(length=200), nullable=True))
        batch_op.create_index(batch_op.f("ix_live_sessions_instance"), ["instance"],
                              unique=False)


def downgrade():
    with op.batch_alter_table("live_sessions", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_live_sessions_instance"))
        batch_op.drop_column("instance")
    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.drop_column("node")
        batch_op.drop_column("sweep_id")
        batch_op.drop_column("grid")
        batch_op.drop_column("kind")
    op.drop_table("sweeps")
    op.drop_table("instances")
