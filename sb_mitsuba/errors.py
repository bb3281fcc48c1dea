"""User-facing errors.

Everything the user can get wrong raises :class:`InputError` at the entry point (the CLI, or
``sb_mitsuba.stylize``, i.e. :func:`sb_mitsuba.optim.optimize.stylize`). The CLI prints its message
on one line and exits with status 2; ``--debug`` shows the traceback.

Owns the error types; it must not import anything of the package.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: a missing file, a corrupt image, a parameter out of range.

    The message says what is wrong (expected vs. actual) and how to fix it.
    """


class SetupError(RuntimeError):
    """The machine lacks something the program needs (libLLVM, a CUDA device ...)."""


class OutputError(RuntimeError):
    """An output cannot be written: the disk is full, the folder is read-only, a file is over
    the size limit. The message names the file and the reason; every file written before it
    is intact (all writes are atomic). The CLI prints it on one line and exits with status 1.
    """
