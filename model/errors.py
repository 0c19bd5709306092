"""Errors shared by every layer: bad input from the user of a library function or a command.

The library, the service and the clients raise `UsageError` for input a caller can fix (a flag, a file, a line);
the `cuae` command line prints it as `error: ...` and exits with code 2. It lives at the bottom of
the import graph so that no layer below the command line has to import it.
"""

from __future__ import annotations


class UsageError(Exception):
    """Bad input from the user (a flag, a file, a line): printed as `error: ...`, exit code 2."""
