"""Errors that name the input at fault, and how every MPI rank learns of them.

A run never hangs on an error: an error is either met by every rank together (it is then
*collective*: the command line prints it once and every rank exits with status 1) or the
command line ends the whole job with ``MPI.COMM_WORLD.Abort`` after printing it. Work that
runs on one rank only (writing files on rank 0) or that may fail differently on different
ranks (reading a file) goes through :func:`agreed`, which turns a failure on any rank into
the same collective error on all of them. Work that itself calls collective operations
(PETSc's, which may fail on one rank while the others wait inside them) goes through
:func:`agreed_or_abort`: an error met by a subset of ranks becomes collective when the others
come back in time, and otherwise ends the job with ``MPI_Abort``.

Messages are cut (:func:`cut`): a value quoted in an error (a 100 MB string in a scene)
never makes an error line longer than ``MESSAGE_LIMIT`` characters.
"""

from __future__ import annotations

import sys
import time

MESSAGE_LIMIT = 2000  # characters of an error's message; the middle of a longer one is cut
PEER_WAIT_S = 10.0    # how long a failing rank waits for the others to learn of its error
POLL_S = 0.01


def cut(text: str, limit: int = MESSAGE_LIMIT) -> str:
    """``text`` with its middle replaced by a count of the characters left out, if it is
    longer than ``limit`` (the start names the file and field, the end what was expected)."""
    text = str(text)
    if len(text) <= limit:
        return text
    keep = max(limit - 40, 2) // 2
    return f"{text[:keep]}...[{len(text) - 2 * keep:,} characters cut]...{text[-keep:]}"


class GranfemError(Exception):
    """Base of granfem's errors; ``collective`` is true when every rank raised it. Its
    message is cut to ``MESSAGE_LIMIT`` characters (the one place values in messages are
    cut)."""

    collective = False

    def __init__(self, *args):
        super().__init__(*(cut(a) if isinstance(a, str) else a for a in args))


class InputError(GranfemError, ValueError):
    """Bad input: ``InputError(source, field, expected)``.

    The command line prints ``str(error)`` and exits non-zero, without a traceback.
    """

    def __init__(self, source, field, expected):
        self.source = cut(source, MESSAGE_LIMIT // 4)
        self.field = cut(field, MESSAGE_LIMIT // 4)
        self.expected = cut(expected, MESSAGE_LIMIT // 2)
        super().__init__(f"{self.source}: field '{self.field}': {self.expected}")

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


def abort(comm, message: str, code: int = 1) -> None:
    """Print ``message`` (with this rank's number under MPI) and end the whole job: the other
    ranks may be waiting for this one in a collective call. On one rank, only prints."""
    prefix = f"[rank {comm.Get_rank()}] " if comm.Get_size() > 1 else ""
    print(prefix + message, file=sys.stderr, flush=True)
    if comm.Get_size() > 1:
        sys.stdout.flush()
        comm.Abort(code)


def agreed_or_abort(comm, action, *args, wait_s: float = PEER_WAIT_S, **kwargs):
    """``action(*args, **kwargs)`` on every rank, where ``action`` itself calls collective
    operations (a PETSc set-up or solve) and may raise a granfem error on some ranks only
    (PETSc opens a viewer's file on rank 0 alone).

    Every rank then reports whether it failed (a non-blocking all-gather). If any did, every
    rank raises the lowest failing rank's error, marked collective, so that collective
    clean-up (destroying the solver) finds every rank. A failing rank waits at most
    ``wait_s`` for the others: a rank that does not come back is stuck inside the collective
    call the failing rank left, and the failing rank then prints its error and ends the
    job (:func:`abort`). A rank that did not fail waits for the others without a limit
    (a failing one ends the job if needed)."""
    from array import array

    from mpi4py import MPI

    result, error = None, None
    try:
        result = action(*args, **kwargs)
    except GranfemError as exc:
        error = exc
    mine = array("b", [error is not None])
    flags = array("b", bytes(comm.Get_size()))
    request = comm.Iallgather([mine, MPI.SIGNED_CHAR], [flags, MPI.SIGNED_CHAR])
    if error is None:
        request.Wait()
    else:
        deadline = time.monotonic() + wait_s
        while not request.Test():
            if time.monotonic() > deadline:
                abort(comm, f"granfem: error: {error} (the other ranks did not come back "
                            f"within {wait_s:g} s: ending the job)")
                raise error  # one rank (abort printed it): the command line reports it
            time.sleep(POLL_S)
    if any(flags):
        errors = comm.allgather(error)
        raise collective(next(e for e in errors if e is not None))
    return result
