"""Helper modules of the benchmark entry points (``benchmarks/*.py``); none is run on its own.

Each ``lib/<mode>.py`` holds the body of one mode of an entry point: ``configure(parser)`` adds
its options, ``run(args)`` does the work (:func:`run_mode` joins the two). The entry points put
``benchmarks/`` on ``sys.path`` and import ``lib.<mode>``; ``cold_run.sh`` is the shared body
that ``demo_run.sh`` and ``paper_run.sh`` source.
"""

from __future__ import annotations

import argparse
from types import ModuleType


def pop_flag(argv: list[str], flags) -> tuple[str | None, list[str]]:
    """The one of ``flags`` present in ``argv`` (None if none) and ``argv`` without it; more
    than one of them is an error."""
    found = [a for a in argv if a in flags]
    if len(found) > 1:
        raise SystemExit(f"error: {' and '.join(found)} cannot be combined")
    if not found:
        return None, argv
    rest = list(argv)
    rest.remove(found[0])
    return found[0], rest


def pop_option(argv: list[str], name: str) -> tuple[str | None, list[str]]:
    """The value of ``name VALUE`` or ``name=VALUE`` in ``argv`` (None if absent) and ``argv``
    without it."""
    for i, a in enumerate(argv):
        if a == name and i + 1 < len(argv):
            return argv[i + 1], argv[:i] + argv[i + 2:]
        if a.startswith(name + "="):
            return a.split("=", 1)[1], argv[:i] + argv[i + 1:]
    return None, argv


def run_mode(module: ModuleType, argv: list[str], prog: str) -> int:
    """Parse ``argv`` with ``module.configure``'s options (help: the module's docstring) and
    return ``module.run``'s exit status (0 for None)."""
    p = argparse.ArgumentParser(prog=prog, description=module.__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    module.configure(p)
    return module.run(p.parse_args(argv)) or 0
