"""User-facing errors.

Everything the user can get wrong raises :class:`InputError` at the entry point (the CLI, or
``sb_mitsuba.stylize``, i.e. :func:`sb_mitsuba.optimize.stylize`). The CLI prints its message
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
