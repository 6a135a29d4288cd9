"""initial schema: extractions, samples, idempotent requests

Revision ID: 0001
Revises:
Create Date: 2026-12-13 22:17:51.469703
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade():
    op.create_table(
        "extractions",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("tooth", sa.Integer(), nullable=False),
        sa.Column("group", sa.String(length=16), nullable=False),
        sa.Column("jaw", sa.String(length=8), nullable=False),
        sa.Column("operator", sa.String(length=200), nullable=False),
        sa.Column("operator_level", sa.String(length=16), nullable=False),
        sa.Column("successful", sa.Boolean(), nullable=False),
        sa.Column("specimen", sa.String(length=200), nullable=False),
        sa.Column("notes", sa.Text(), nullable=False),
        sa.Column("tooth_frame", sa.JSON(), nullable=True),
        sa.Column("n_samples", sa.Integer(), nullable=False),
        sa.Column("duration_s", sa.Float(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_extractions")),
    )
    with op.batch_alter_table("extractions", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_extractions_group"), ["group"], unique=False)
        batch_op.create_index(
            "ix_extractions_level_successful", ["operator_level", "successful"], unique=False
        )
        batch_op.create_index(batch_op.f("ix_extractions_operator"), ["operator"], unique=False)

    op.create_table(
        "idempotent_requests",
        sa.Column("key", sa.String(length=200), nullable=False),
        sa.Column("route", sa.String(length=64), nullable=False),
        sa.Column("fingerprint", sa.String(length=64), nullable=False),
        sa.Column("status_code", sa.Integer(), nullable=False),
        sa.Column("body", sa.Text(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("key", "route", name=op.f("pk_idempotent_requests")),
    )
    op.create_table(
        "extraction_samples",
        sa.Column("extraction_id", sa.String(length=32), nullable=False),
        sa.Column("t", sa.LargeBinary(), nullable=False),
        sa.Column("position", sa.LargeBinary(), nullable=False),
        sa.Column("quaternion", sa.LargeBinary(), nullable=False),
        sa.Column("force", sa.LargeBinary(), nullable=False),
        sa.Column("torque", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["extraction_id"],
            ["extractions.id"],
            name=op.f("fk_extraction_samples_extraction_id_extractions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("extraction_id", name=op.f("pk_extraction_samples")),
    )


def downgrade():
    op.drop_table("extraction_samples")
    op.drop_table("idempotent_requests")
    with op.batch_alter_table("extractions", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_extractions_operator"))
        batch_op.drop_index("ix_extractions_level_successful")
        batch_op.drop_index(batch_op.f("ix_extractions_group"))

    op.drop_table("extractions")
