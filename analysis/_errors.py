"""The project's one exception tree.

Every error a user can trigger is a :class:`MotionLibError`; the CLI prints its
message as one line and exits with code 1.  ``AnalysisError`` also derives from
``ValueError`` so that pure-numpy callers can catch the usual type.
"""

from __future__ import annotations


class MotionLibError(Exception):
    """Base of every error motionlib raises on purpose.

    Parameters
    ----------
    *args
        The message (one line).
    params : tuple of str, optional
        Names of the Python parameters the message speaks of, as written in it
        (``"stature must be ..."``), so that a front end can put its own spelling in
        their place: the CLI writes ``--stature``.
    """

    def __init__(self, *args: object, params: tuple[str, ...] = ()) -> None:
        super().__init__(*args)
        self.params = tuple(params)


class AnalysisError(MotionLibError, ValueError):
    """Bad input to the analysis functions (names the channel and what is wrong)."""


class ParseError(MotionLibError, ValueError):
    """A motion file could not be read; the message names file, line and field."""

    def __init__(self, path: str, line: int | None, message: str) -> None:
        self.path = str(path)
        self.line = line
        self.detail = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class SchemaError(MotionLibError):
    """The library's database schema is missing, too old or inconsistent."""


class LibraryLocked(MotionLibError):
    """Another process holds the library's DuckDB file."""


class NotFound(MotionLibError, KeyError):
    """A motion, channel, joint or parameter set that does not exist."""

    def __str__(self) -> str:  # KeyError would add quotes around the message
        return str(self.args[0]) if self.args else ""


class QueryError(MotionLibError, ValueError):
    """A search query that cannot be parsed; the message points at the column."""


class RetargetError(MotionLibError):
    """MoM could not produce a valid motion (infeasible target, no skeleton, ...)."""


class DamagedLibrary(MotionLibError):
    """Stored data failed its checks: the catalog file or a frames file is damaged.

    The message names the library and says what to do (``Library.check()``,
    ``Library.repair()``; the CLI names its commands); the rest of the library keeps working.
    """


class DamagedMotion(DamagedLibrary):
    """A stored motion's frames are missing, unreadable or differ from their digest.

    Attributes
    ----------
    library : str
        The library directory.
    motion_id : int
    name : str
    file : str
        The frames file (path) holding the motion.
    problem : str
        What failed (missing file, Parquet page checksum, digest mismatch, ...).
    """

    def __init__(self, library: str, motion_id: int, name: str, file: str, problem: str) -> None:
        self.library = str(library)
        self.motion_id = int(motion_id)
        self.name = str(name)
        self.file = str(file)
        self.problem = str(problem)
        super().__init__(
            f"library {self.library}: motion {self.motion_id} ({self.name}) is damaged: "
            f"{self.problem} in frames file {self.file}; `Library.check()` lists the damage "
            "and `Library.repair()` restores it from its source file")

    def __reduce__(self) -> tuple:  # picklable across worker processes
        return type(self), (self.library, self.motion_id, self.name, self.file, self.problem)
