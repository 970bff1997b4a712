"""Initial catalog: skeletons, motions, channels, parameter sets, structures, effectors, variants.

Revision ID: 0001
Revises:
Create Date: 2026-12-13

In this first layout each structure row carries its SMSR string inline
(``structures.string``, ``structures.n_segments``); revision 0002 moves the strings
into a dictionary table.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

_SEQUENCES = ("skeletons_id_seq", "motions_id_seq", "channel_names_id_seq", "param_sets_id_seq")


def _key(seq: str, type_=sa.BigInteger) -> sa.Column:
    return sa.Column("id", type_, primary_key=True, server_default=sa.text(f"nextval('{seq}')"))


def upgrade() -> None:
    for seq in _SEQUENCES:
        op.execute(f"CREATE SEQUENCE {seq}")
    op.create_table(
        "skeletons",
        _key("skeletons_id_seq"),
        sa.Column("hash", sa.String, nullable=False, unique=True),
        sa.Column("n_joints", sa.Integer, nullable=False),
        sa.Column("root", sa.String, nullable=False),
        sa.Column("joints", sa.String, nullable=False),
        sa.Column("channel_layout", sa.ARRAY(sa.String), nullable=False),
        sa.Column("unit_m", sa.Double),
        sa.Column("up_axis", sa.String),
        sa.Column("segment_map", sa.String, nullable=False),
        sa.Column("created_at", sa.DateTime, nullable=False),
    )
    op.create_table(
        "motions",
        _key("motions_id_seq"),
        sa.Column("name", sa.String, nullable=False),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("origin", sa.String, nullable=False),
        sa.Column("source_path", sa.String),
        sa.Column("content_hash", sa.String, nullable=False),
        sa.Column("file_size", sa.BigInteger),
        sa.Column("format", sa.String, nullable=False),
        sa.Column("fps", sa.Double, nullable=False),
        sa.Column("file_fps", sa.Double),
        sa.Column("n_frames", sa.Integer, nullable=False),
        sa.Column("first_frame", sa.Integer, nullable=False),
        sa.Column("duration_s", sa.Double, nullable=False),
        sa.Column("n_channels", sa.Integer, nullable=False),
        sa.Column("unit_m", sa.Double),
        sa.Column("up_axis", sa.String),
        sa.Column("skeleton_id", sa.BigInteger, sa.ForeignKey("skeletons.id")),
        sa.Column("subject", sa.String),
        sa.Column("trial", sa.String),
        sa.Column("description", sa.String),
        sa.Column("category", sa.String),
        sa.Column("meta", sa.String, nullable=False),
        sa.Column("notes", sa.String, nullable=False),
        sa.Column("frames_file", sa.String, nullable=False),
        sa.Column("frames_row_group", sa.Integer, nullable=False),
        sa.Column("ingested_at", sa.DateTime, nullable=False),
        sa.Column("superseded_by", sa.BigInteger),
    )
    op.create_table(
        "channel_names",
        _key("channel_names_id_seq", sa.Integer),
        sa.Column("name", sa.String, nullable=False),
        sa.Column("joint", sa.String, nullable=False),
        sa.Column("kind", sa.String, nullable=False),
        sa.Column("axis", sa.String, nullable=False),
        sa.UniqueConstraint("name", "joint", "kind", "axis"),
    )
    # channels and structures: no keys on purpose (see store/library/_models.py).
    op.create_table(
        "channels",
        sa.Column("motion_id", sa.BigInteger, nullable=False),
        sa.Column("idx", sa.Integer, nullable=False),
        sa.Column("name_id", sa.Integer, nullable=False),
    )
    op.create_table(
        "param_sets",
        _key("param_sets_id_seq", sa.Integer),
        sa.Column("eps_slope", sa.Double, nullable=False),
        sa.Column("eps_time", sa.Double, nullable=False),
        sa.Column("eps_dx", sa.Double, nullable=False),
        sa.Column("eps_dx_position_m", sa.Double, nullable=False),
        sa.Column("analysis_version", sa.Integer, nullable=False),
        sa.Column("complete", sa.Boolean, nullable=False),
        sa.Column("created_at", sa.DateTime, nullable=False),
        sa.Column("note", sa.String),
    )
    op.create_table(
        "structures",
        sa.Column("param_set_id", sa.Integer, nullable=False),
        sa.Column("motion_id", sa.BigInteger, nullable=False),
        sa.Column("channel_idx", sa.Integer, nullable=False),
        sa.Column("name_id", sa.Integer, nullable=False),
        sa.Column("string", sa.String, nullable=False),
        sa.Column("n_segments", sa.Integer, nullable=False),
        sa.Column("boundary_frames", sa.ARRAY(sa.BigInteger), nullable=False),
        sa.Column("boundary_times", sa.ARRAY(sa.Double), nullable=False),
        sa.Column("boundary_values", sa.ARRAY(sa.Double), nullable=False),
    )
    op.create_table(
        "effectors",
        sa.Column("motion_id", sa.BigInteger, sa.ForeignKey("motions.id"), primary_key=True),
        sa.Column("effector", sa.String, primary_key=True),
        sa.Column("joint", sa.String, nullable=False),
        sa.Column("x_m", sa.Double, nullable=False),
        sa.Column("y_m", sa.Double, nullable=False),
        sa.Column("z_m", sa.Double, nullable=False),
    )
    op.create_table(
        "variants",
        sa.Column("motion_id", sa.BigInteger, sa.ForeignKey("motions.id"), primary_key=True),
        sa.Column("source_motion_id", sa.BigInteger, sa.ForeignKey("motions.id"), nullable=False),
        sa.Column("kind", sa.String, nullable=False),
        sa.Column("target", sa.String, nullable=False),
        sa.Column("params", sa.String, nullable=False),
        sa.Column("report", sa.String, nullable=False),
        sa.Column("created_at", sa.DateTime, nullable=False),
    )


def downgrade() -> None:
    for table in ("variants", "effectors", "structures", "param_sets", "channels",
                  "channel_names", "motions", "skeletons"):
        op.drop_table(table)
    for seq in _SEQUENCES:
        op.execute(f"DROP SEQUENCE {seq}")
