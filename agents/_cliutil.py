"""Shared pieces of the ``jamgym`` subcommands: input errors and output checks.

Every subcommand checks its input and its outputs before any work starts: bad input is
reported as ``jamgym COMMAND: error: MESSAGE`` on stderr with exit status 2 (argparse's
convention, the one ``jamgym train ppo`` follows), never as a traceback; an output
folder that cannot be written, or that already holds the results of an earlier run, is
refused then, not after the episodes or simulations have run.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterable
from pathlib import Path

__all__ = ["UsageError", "INPUT_ERRORS", "usage_error", "prepare_out"]


class UsageError(ValueError):
    """Bad command-line input; the message names the flag, the value and the valid range."""


#: exceptions that the input checks of a subcommand raise (reported without traceback)
INPUT_ERRORS: tuple[type[BaseException], ...] = (ValueError, TypeError, FileNotFoundError,
                                                 ImportError)


def usage_error(command: str, err: BaseException | str) -> int:
    """Print ``jamgym COMMAND: error: ERR`` on stderr; returns exit status 2."""
    print(f"jamgym {command}: error: {err}", file=sys.stderr)
    return 2


def prepare_out(out: str | os.PathLike, files: Iterable[str] = (), *, flag: str = "--out",
                overwrite: bool = False, overwrite_flag: str = "--overwrite") -> Path:
    """Make sure ``out`` is a folder this process can write (creating it) and that each of
    ``files`` (names in it) may be written; returns ``out`` as a path.

    Raises :class:`UsageError` naming ``flag`` and the path when ``out`` is a file or
    cannot be created or written, when one of ``files`` is a folder or a read-only file,
    or when one already exists (results of an earlier run) and ``overwrite`` is false:
    the message names it and ``overwrite_flag``.
    """
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {str(p)!r} exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=p, prefix=".jamgym-write-test-"):
            pass
    except OSError as err:
        raise UsageError(f"{flag} {str(p)!r} cannot be written: "
                         f"{err.strerror or type(err).__name__}") from None
    existing = []
    for name in files:
        f = p / name
        if f.is_dir():
            raise UsageError(f"{flag} {str(p)!r}: {name} is a directory, where the command "
                             "writes a file; remove it or choose another " + flag)
        if f.exists():
            if not os.access(f, os.W_OK):
                raise UsageError(f"{flag} {str(p)!r}: {name} exists and is read-only")
            existing.append(name)
    if existing and not overwrite:
        raise UsageError(f"{flag} {str(p)!r} already holds {', '.join(existing)} from an "
                         f"earlier run: pass {overwrite_flag} to replace "
                         f"{'it' if len(existing) == 1 else 'them'}, or choose another {flag}")
    return p
