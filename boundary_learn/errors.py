"""User-facing error types.

Every error a user can cause (bad path, bad option, a file made for another robot, a corrupted
shard) is raised as a subclass of :class:`BoundaryLearnError`. Its message names the problem and
says what to do. The CLI prints the message on one line and exits with a non-zero code, without a
traceback; library users can catch the base class.
"""

from __future__ import annotations


class BoundaryLearnError(Exception):
    """Base class of every error caused by user input (not by a bug in boundary_learn)."""

    exit_code: int = 2


class RobotModelError(BoundaryLearnError):
    """The URDF / SRDF / meshes could not be read or are inconsistent."""


class MeshNotFoundError(RobotModelError):
    """A collision mesh path in the URDF does not resolve to a file."""


class SrdfError(RobotModelError):
    """The SRDF is malformed or names links the URDF does not have."""


class DatasetError(BoundaryLearnError):
    """A dataset directory is missing, corrupted, or inconsistent with the request."""


class DatasetCorruptedError(DatasetError):
    """A shard's checksum, size or layout does not match the manifest."""


class DatasetConfigMismatchError(DatasetError):
    """An existing output directory was made with a different configuration or robot."""


class RobotMismatchError(BoundaryLearnError):
    """A dataset or model was made for a different robot (URDF hash or joint order differ)."""


class ConfigError(BoundaryLearnError):
    """An option value is out of range or inconsistent."""


class OutputExistsError(BoundaryLearnError):
    """An output file or directory exists and would be replaced (pass ``--force`` to allow it)."""


class DiskSpaceError(BoundaryLearnError):
    """The estimated output does not fit on the disk (pass ``--force`` to try anyway)."""


class WorkerError(BoundaryLearnError):
    """A worker process died (killed, out of memory) before returning its shard."""


class JointLimitError(BoundaryLearnError, ValueError):
    """A configuration q lies outside the joint limits a model was trained within."""


class CompilerError(BoundaryLearnError):
    """The generated C code could not be compiled: no C compiler on the PATH, or it failed."""
