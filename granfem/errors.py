"""Errors that name the input at fault: the file, the field and what was expected."""


class InputError(ValueError):
    """Bad input: ``InputError(source, field, expected)``.

    The command line prints ``str(error)`` and exits non-zero, without a traceback.
    """

    def __init__(self, source, field, expected):
        self.source = str(source)
        self.field = field
        self.expected = expected
        super().__init__(f"{self.source}: field '{field}': {expected}")


class SolverError(RuntimeError):
    """A solve that did not converge or could not be trusted: an error, never a number."""
