"""live sessions

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13 23:51:14.253388
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade():
    op.create_table(
        "live_sessions",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("library_id", sa.String(length=32), nullable=False),
        sa.Column("tooth", sa.Integer(), nullable=False),
        sa.Column("group", sa.String(length=16), nullable=False),
        sa.Column("student", sa.String(length=200), nullable=False),
        sa.Column("tooth_frame", sa.JSON(), nullable=True),
        sa.Column("lookahead_s", sa.Float(), nullable=False),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("token_hash", sa.String(length=64), nullable=False),
        sa.Column("owner_hash", sa.String(length=64), nullable=True),
        sa.Column("last_seq", sa.BigInteger(), nullable=True),
        sa.Column("counts", sa.JSON(), nullable=False),
        sa.Column("summary", sa.JSON(), nullable=True),
        sa.Column("events", sa.JSON(), nullable=True),
        sa.Column("extraction_id", sa.String(length=32), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(
            ["library_id"], ["libraries.id"], name=op.f("fk_live_sessions_library_id_libraries")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_live_sessions")),
        sa.UniqueConstraint("token_hash", name=op.f("uq_live_sessions_token_hash")),
    )
    with op.batch_alter_table("live_sessions", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_live_sessions_library_id"), ["library_id"], unique=False
        )
        batch_op.create_index(
            batch_op.f("ix_live_sessions_owner_hash"), ["owner_hash"], unique=False
        )
        batch_op.create_index(batch_op.f("ix_live_sessions_state"), ["state"], unique=False)
        batch_op.create_index(batch_op.f("ix_live_sessions_student"), ["student"], unique=False)

    op.create_table(
        "live_session_chunks",
        sa.Column("id", sa.Integer(), autoincrement=True, nullable=False),
        sa.Column("session_id", sa.String(length=32), nullable=False),
        sa.Column("first_seq", sa.BigInteger(), nullable=False),
        sa.Column("last_seq", sa.BigInteger(), nullable=False),
        sa.Column("n_rows", sa.Integer(), nullable=False),
        sa.Column("rows", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["live_sessions.id"],
            name=op.f("fk_live_session_chunks_session_id_live_sessions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_live_session_chunks")),
    )
    with op.batch_alter_table("live_session_chunks", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_live_session_chunks_session_id"), ["session_id"], unique=False
        )


def downgrade():
    with op.batch_alter_table("live_session_chunks", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_live_session_chunks_session_id"))

    op.drop_table("live_session_chunks")
    with op.batch_alter_table("live_sessions", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_live_sessions_student"))
        batch_op.drop_index(batch_op.f("ix_live_sessions_state"))
        batch_op.drop_index(batch_op.f("ix_live_sessions_owner_hash"))
        batch_op.drop_index(batch_op.f("ix_live_sessions_library_id"))

    op.drop_table("live_sessions")
