"""Output locations checked before the work: a minutes-long run must not end in EROFS.

`check_output_dir(path, flag)` creates the directory if needed and proves it writable with a
probe file, or raises `OutputError`, one line naming the path, the reason and the fix. The
commands call it before they build or simulate anything (drake_swing.apps.cli).
"""

import errno
import os
import tempfile
from pathlib import Path


class OutputError(ValueError):
    """An output location cannot be written; the message names it and the fix."""


def check_output_dir(path: Path, flag: str = "--output") -> Path:
    """`path` as a writable directory (created when missing), or OutputError (module doc)."""
    path = Path(path)
    where = f"{flag} {path}"
    if path.exists() and not path.is_dir():
        raise OutputError(f"{where} is a file, not a directory: give a directory (it is "
                          f"created when missing)")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-probe-"):
            pass
    except OSError as e:
        reason = e.strerror or type(e).__name__
        if e.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
            fix = "give a writable location"
        elif e.errno == errno.ENOSPC:
            fix = "free some space or give another location"
        elif e.errno in (errno.ENOTDIR, errno.EEXIST):
            fix = "a parent of it is a file; give a directory path"
        else:
            fix = "give another location"
        raise OutputError(f"{where} cannot be written ({reason}): {fix}") from e
    return path


def replace_file(path: Path, text: str) -> None:
    """Writes `text` to `path` through a temporary file and a rename: never half written."""
    path = Path(path)
    fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
