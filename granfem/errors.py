"""Errors that name the input at fault, and how every MPI rank learns of them.

A run never hangs on an error: an error is either met by every rank together (it is then
*collective*: the command line prints it once and every rank exits with status 1) or the
command line ends the whole job with ``MPI.COMM_WORLD.Abort`` after printing it. Work that
runs on one rank only (writing files on rank 0) or that may fail differently on different
ranks (reading a file) goes through :func:`agreed`, which turns a failure on any rank into
the same collective error on all of them.
"""

from __future__ import annotations


class GranfemError(Exception):
    """Base of granfem's errors; ``collective`` is true when every rank raised it."""

    collective = False


class InputError(GranfemError, ValueError):
    """Bad input: ``InputError(source, field, expected)``.

    The command line prints ``str(error)`` and exits non-zero, without a traceback.
    """

    def __init__(self, source, field, expected):
        self.source = str(source)
        self.field = field
        self.expected = expected
        super().__init__(f"{self.source}: field '{field}': {expected}")

    def __reduce__(self):  # picklable, so that every rank can raise the same error
        return (type(self), (self.source, self.field, self.expected))


class SolverError(GranfemError, RuntimeError):
    """A solve that did not converge or could not be trusted: an error, never a number."""


def collective(error: GranfemError) -> GranfemError:
    """Mark ``error`` as raised on every rank (returns it, for ``raise collective(...)``)."""
    error.collective = True
    return error


def agreed(comm, action, *args, root: int | None = None, **kwargs):
    """``action(*args, **kwargs)`` on every rank (or on ``root`` only, its result broadcast),
    then agreement: if it raised a granfem error or an OSError on any rank, every rank
    raises the lowest failing rank's error (an OSError as an InputError naming its file),
    marked collective. Other exceptions (bugs) propagate on the rank that met them, where
    the command line aborts the job.

    ``action`` must not call collective operations itself (a failing rank would skip them)."""
    result, error = None, None
    if root is None or comm.Get_rank() == root:
        try:
            result = action(*args, **kwargs)
        except GranfemError as exc:
            error = exc
        except OSError as exc:
            error = InputError(exc.filename or "<file>", "file", f"a file or folder that can "
                               f"be read and written ({exc.strerror or exc})")
    errors = comm.allgather(error)
    failed = next((e for e in errors if e is not None), None)
    if failed is not None:
        raise collective(failed)
    return result if root is None else comm.bcast(result, root=root)
