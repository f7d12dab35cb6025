"""The errors cdjax raises for what a user gave it (the bottom of the import graph).

* :class:`InputError` — invalid user input: a config key or value, a command-line
  argument, a path.  The message names the offending field (or file) and the fix.
* :class:`FileFormatError` — a file that is missing, is not HDF5, or is not a cdjax
  file of the kind wanted (another kind, an unknown format, an incomplete file).

Both are ``ValueError``\\ s; ``cdjax`` (the CLI) reports either as one line
``cdjax: error: …`` and exits with status 2.
"""

from __future__ import annotations


class InputError(ValueError):
    """Invalid user input.  The message names the offending field and the fix."""


class FileFormatError(InputError):
    """A file that cannot be read as the cdjax file wanted: missing, not HDF5, a cdjax
    file of another kind, a format this cdjax does not read, or incomplete.  The message
    names the file, what it is and what was expected."""
