"""SQLAlchemy 2.0 models of the library catalog (``catalog.duckdb``).

These classes describe the schema at the newest Alembic revision; the migrations in
``migrations/versions`` are written by hand to produce exactly this (a test compares
the two through ``information_schema``, because duckdb-engine cannot reflect).

Keys come from explicit sequences (DuckDB has no SERIAL/IDENTITY through
duckdb-engine).  The two large fact tables, ``channels`` and ``structures`` (one row
per motion x channel, i.e. millions of rows), carry **no** primary-key, unique or
foreign-key constraint: DuckDB backs each of those with an ART index that must fit in
memory and is updated row by row, and that would dominate ingest time and memory.
Their integrity comes from the single writer that inserts a motion's rows in one
transaction; lookups by motion use DuckDB's zonemaps (rows arrive in motion order).
The mapper still needs a primary key, so ``__mapper_args__`` names one.

JSON documents (metadata, notes, reports) are stored as VARCHAR holding JSON text, so
that DuckDB's ``json_extract`` works on them and no dialect-specific JSON type is needed.
SQLAlchemy models never leave ``store/``: the library API returns plain dicts and the
domain objects of ``retarget``.
"""

from __future__ import annotations

from datetime import datetime
from typing import ClassVar

from sqlalchemy import (
    ARRAY,
    BigInteger,
    Boolean,
    DateTime,
    Double,
    ForeignKey,
    Integer,
    Sequence,
    String,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

skeletons_id_seq = Sequence("skeletons_id_seq")
motions_id_seq = Sequence("motions_id_seq")
channel_names_id_seq = Sequence("channel_names_id_seq")
param_sets_id_seq = Sequence("param_sets_id_seq")
strings_id_seq = Sequence("strings_id_seq")

SEQUENCES = (skeletons_id_seq, motions_id_seq, channel_names_id_seq, param_sets_id_seq,
             strings_id_seq)


class Base(DeclarativeBase):
    pass


class SkeletonRow(Base):
    """A joint hierarchy, shared by every motion recorded on it (deduplicated by hash)."""

    __tablename__ = "skeletons"

    id: Mapped[int] = mapped_column(BigInteger, skeletons_id_seq, primary_key=True,
                                    server_default=skeletons_id_seq.next_value())
    #: sha256 of the canonical JSON of joints + unit + up axis.
    hash: Mapped[str] = mapped_column(String, nullable=False, unique=True)
    n_joints: Mapped[int] = mapped_column(Integer, nullable=False)
    root: Mapped[str] = mapped_column(String, nullable=False)
    #: JSON list of {name, parent, offset, channels, end_site, axis}.
    joints: Mapped[str] = mapped_column(String, nullable=False)
    channel_layout: Mapped[list[str]] = mapped_column(ARRAY(String), nullable=False)
    unit_m: Mapped[float | None] = mapped_column(Double)
    up_axis: Mapped[str | None] = mapped_column(String)
    #: JSON {role: joint}, e.g. {"right_hand": "RightHand", "left_foot": "LeftToeBase"}.
    segment_map: Mapped[str] = mapped_column(String, nullable=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, nullable=False)


class SkeletonBodyMapRow(Base):
    """The user's body map of a skeleton (``ingest --body-map``); no row: the rules alone."""

    __tablename__ = "skeleton_body_maps"

    skeleton_id: Mapped[int] = mapped_column(BigInteger, ForeignKey("skeletons.id"), primary_key=True)
    #: JSON {landmark: node}.
    body_map: Mapped[str] = mapped_column(String, nullable=False)


class MotionRow(Base):
    """A stored motion: an ingested file version or a MoM variant."""

    __tablename__ = "motions"

    id: Mapped[int] = mapped_column(BigInteger, motions_id_seq, primary_key=True,
                                    server_default=motions_id_seq.next_value())
    #: Usually the file stem (``02_06``); with ``version`` it forms the ``name@version`` id.
    name: Mapped[str] = mapped_column(String, nullable=False)
    version: Mapped[int] = mapped_column(Integer, nullable=False)
    #: ``"file"`` (ingested) or ``"variant"`` (made by MoM / generalization).
    origin: Mapped[str] = mapped_column(String, nullable=False)
    source_path: Mapped[str | None] = mapped_column(String)
    content_hash: Mapped[str] = mapped_column(String, nullable=False)
    file_size: Mapped[int | None] = mapped_column(BigInteger)
    format: Mapped[str] = mapped_column(String, nullable=False)
    fps: Mapped[float] = mapped_column(Double, nullable=False)
    #: Frame rate written in the file (differs from ``fps`` when metadata corrected it).
    file_fps: Mapped[float | None] = mapped_column(Double)
    n_frames: Mapped[int] = mapped_column(Integer, nullable=False)
    first_frame: Mapped[int] = mapped_column(Integer, nullable=False)
    duration_s: Mapped[float] = mapped_column(Double, nullable=False)
    n_channels: Mapped[int] = mapped_column(Integer, nullable=False)
    unit_m: Mapped[float | None] = mapped_column(Double)
    up_axis: Mapped[str | None] = mapped_column(String)
    skeleton_id: Mapped[int | None] = mapped_column(BigInteger, ForeignKey("skeletons.id"))
    subject: Mapped[str | None] = mapped_column(String)
    trial: Mapped[str | None] = mapped_column(String)
    description: Mapped[str | None] = mapped_column(String)
    category: Mapped[str | None] = mapped_column(String)
    #: JSON object: format header fields and anything else the reader reported.
    meta: Mapped[str] = mapped_column(String, nullable=False)
    #: JSON list of notes made at ingest (T-pose skipped, fps corrected, no effectors...).
    notes: Mapped[str] = mapped_column(String, nullable=False)
    #: Parquet file (relative to ``frames/``) and row group holding the frames.
    frames_file: Mapped[str] = mapped_column(String, nullable=False)
    frames_row_group: Mapped[int] = mapped_column(Integer, nullable=False)
    ingested_at: Mapped[datetime] = mapped_column(DateTime, nullable=False)
    #: Id of the newer version of the same source path; NULL while current.
    superseded_by: Mapped[int | None] = mapped_column(BigInteger)


class ChannelNameRow(Base):
    """Dictionary of channel identities (a library has few distinct channels)."""

    __tablename__ = "channel_names"
    __table_args__ = (UniqueConstraint("name", "joint", "kind", "axis"),)

    id: Mapped[int] = mapped_column(Integer, channel_names_id_seq, primary_key=True,
                                    server_default=channel_names_id_seq.next_value())
    name: Mapped[str] = mapped_column(String, nullable=False)
    joint: Mapped[str] = mapped_column(String, nullable=False)
    kind: Mapped[str] = mapped_column(String, nullable=False)
    axis: Mapped[str] = mapped_column(String, nullable=False)


class ChannelRow(Base):
    """Column ``idx`` of a motion's frames is channel ``name_id``."""

    __tablename__ = "channels"

    motion_id: Mapped[int] = mapped_column(BigInteger, nullable=False)
    idx: Mapped[int] = mapped_column(Integer, nullable=False)
    name_id: Mapped[int] = mapped_column(Integer, nullable=False)

    __mapper_args__: ClassVar[dict] = {"primary_key": ["motion_id", "idx"]}


class ParamSetRow(Base):
    """One set of SMSR thresholds; ``complete`` once every motion has been analysed with it."""

    __tablename__ = "param_sets"

    id: Mapped[int] = mapped_column(Integer, param_sets_id_seq, primary_key=True,
                                    server_default=param_sets_id_seq.next_value())
    eps_slope: Mapped[float] = mapped_column(Double, nullable=False)
    eps_time: Mapped[float] = mapped_column(Double, nullable=False)
    eps_dx: Mapped[float] = mapped_column(Double, nullable=False)
    #: Displacement threshold of translation channels in metres (converted per motion).
    eps_dx_position_m: Mapped[float] = mapped_column(Double, nullable=False)
    analysis_version: Mapped[int] = mapped_column(Integer, nullable=False)
    complete: Mapped[bool] = mapped_column(Boolean, nullable=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, nullable=False)
    note: Mapped[str | None] = mapped_column(String)


class StringRow(Base):
    """Dictionary of SMSR strings with their symbol counts (for cheap filters)."""

    __tablename__ = "strings"

    id: Mapped[int] = mapped_column(BigInteger, strings_id_seq, primary_key=True,
                                    server_default=strings_id_seq.next_value())
    string: Mapped[str] = mapped_column(String, nullable=False, unique=True)
    n_segments: Mapped[int] = mapped_column(Integer, nullable=False)
    n_u: Mapped[int] = mapped_column(Integer, nullable=False)
    n_d: Mapped[int] = mapped_column(Integer, nullable=False)
    n_s: Mapped[int] = mapped_column(Integer, nullable=False)


class StructureRow(Base):
    """SMSR of one channel of one motion under one parameter set.

    ``boundary_frames`` index the stored frames (0 = first stored frame; add the
    motion's ``first_frame`` for the file's numbering); times are seconds from the
    first stored frame.
    """

    __tablename__ = "structures"

    param_set_id: Mapped[int] = mapped_column(Integer, nullable=False)
    motion_id: Mapped[int] = mapped_column(BigInteger, nullable=False)
    channel_idx: Mapped[int] = mapped_column(Integer, nullable=False)
    name_id: Mapped[int] = mapped_column(Integer, nullable=False)
    string_id: Mapped[int] = mapped_column(BigInteger, nullable=False)
    boundary_frames: Mapped[list[int]] = mapped_column(ARRAY(BigInteger), nullable=False)
    boundary_times: Mapped[list[float]] = mapped_column(ARRAY(Double), nullable=False)
    boundary_values: Mapped[list[float]] = mapped_column(ARRAY(Double), nullable=False)

    __mapper_args__: ClassVar[dict] = {"primary_key": ["param_set_id", "motion_id", "channel_idx"]}


class EffectorRow(Base):
    """Final position of an end effector in the task frame (metres; X fwd, Y left, Z up)."""

    __tablename__ = "effectors"

    motion_id: Mapped[int] = mapped_column(BigInteger, ForeignKey("motions.id"), primary_key=True)
    #: Role: ``"right_hand"`` or ``"left_hand"``.
    effector: Mapped[str] = mapped_column(String, primary_key=True)
    joint: Mapped[str] = mapped_column(String, nullable=False)
    x_m: Mapped[float] = mapped_column(Double, nullable=False)
    y_m: Mapped[float] = mapped_column(Double, nullable=False)
    z_m: Mapped[float] = mapped_column(Double, nullable=False)


class EffectorEventRow(Base):
    """Where and when an effector meets an event of the motion (``peak``; migration 0006).

    ``frame`` indexes the stored frames; the position is in the task frame (metres)."""

    __tablename__ = "effector_events"

    motion_id: Mapped[int] = mapped_column(BigInteger, ForeignKey("motions.id"), primary_key=True)
    #: Role: ``"right_hand"`` or ``"left_hand"``.
    effector: Mapped[str] = mapped_column(String, primary_key=True)
    #: ``"peak"`` (retarget.body._events).
    event: Mapped[str] = mapped_column(String, primary_key=True)
    joint: Mapped[str] = mapped_column(String, nullable=False)
    frame: Mapped[int] = mapped_column(BigInteger, nullable=False)
    time_s: Mapped[float] = mapped_column(Double, nullable=False)
    x_m: Mapped[float] = mapped_column(Double, nullable=False)
    y_m: Mapped[float] = mapped_column(Double, nullable=False)
    z_m: Mapped[float] = mapped_column(Double, nullable=False)


class AngleReferenceRow(Base):
    """Which joints' strings are reference-relative, and the reference (migration 0007).

    One row per motion analysed under the rule of one representation per joint
    (docs/store.md): ``reference`` is the JSON of
    :class:`retarget.modification.AngleReference`; ``reference_of`` the motion whose mean
    posture it is (NULL: the motion's own; a variant: its source's).  No row: stored
    before the rule, every string of the file's channels until ``analyze``.  No foreign
    key to ``motions`` (it would block DuckDB ALTERs of that table)."""

    __tablename__ = "angle_references"

    motion_id: Mapped[int] = mapped_column(BigInteger, primary_key=True, autoincrement=False)
    reference_of: Mapped[int | None] = mapped_column(BigInteger)
    #: converted joints (0: every string of the file's channels)
    n_joints: Mapped[int] = mapped_column(Integer, nullable=False)
    #: JSON {"threshold_deg", "joints": {JOINT: {"rotation": [9], "axes": [9], "middle_deg"}}}
    reference: Mapped[str] = mapped_column(String, nullable=False)


class VariantRow(Base):
    """A motion produced from another one (MoM); its frames are an ordinary motion row."""

    __tablename__ = "variants"

    motion_id: Mapped[int] = mapped_column(BigInteger, ForeignKey("motions.id"), primary_key=True)
    source_motion_id: Mapped[int] = mapped_column(BigInteger, ForeignKey("motions.id"),
                                                  nullable=False)
    #: ``"mom"``, ``"generalize"``, ...
    kind: Mapped[str] = mapped_column(String, nullable=False)
    #: JSON: the target (e.g. [x, y, z] in the task frame, metres) or null.
    target: Mapped[str] = mapped_column(String, nullable=False)
    params: Mapped[str] = mapped_column(String, nullable=False)
    report: Mapped[str] = mapped_column(String, nullable=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, nullable=False)


class FrameDigestRow(Base):
    """SHA-256 of a motion's decoded frames (docs/integrity.md), written with the motion.

    No foreign key to ``motions``: a key referencing ``motions`` blocks DuckDB ALTERs of it.
    """

    __tablename__ = "frame_digests"

    motion_id: Mapped[int] = mapped_column(BigInteger, primary_key=True, autoincrement=False)
    #: ``"blake3:<hex>"`` (docs/integrity.md); the prefix names the algorithm.
    digest: Mapped[str] = mapped_column(String, nullable=False)


class DamagedMotionRow(Base):
    """A motion whose frames failed their checks and could not be restored from a source.

    It stays in the catalog (nothing is deleted) and leaves query results.
    """

    __tablename__ = "damaged_motions"

    motion_id: Mapped[int] = mapped_column(BigInteger, primary_key=True, autoincrement=False)
    problem: Mapped[str] = mapped_column(String, nullable=False)
    found_at: Mapped[datetime] = mapped_column(DateTime, nullable=False)


#: Tables in dependency order (parents first), for copying and row counts.
TABLES = ("skeletons", "skeleton_body_maps", "motions", "channel_names", "channels",
          "param_sets", "strings", "structures", "effectors", "effector_events", "variants",
          "frame_digests", "damaged_motions", "angle_references")

metadata = Base.metadata
