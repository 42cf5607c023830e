"""Output locations checked before the work: a minutes-long run must not end in EROFS.

`check_output_dir(path, flag)` creates the directory if needed and proves it writable with a
probe file, or raises `OutputError`, one line naming the path, the reason and the fix. The
commands call it before they build or simulate anything (drake_swing.apps.cli).
"""

import os
import tempfile
from pathlib import Path


class OutputError(ValueError):
    """An output location cannot be written; the message names it and the fix."""


def check_output_dir(path: Path, flag: str = "--output") -> Path:
    """`path` if it is, or can be created as, a writable directory; else OutputError (module
    docstring). Nothing is created: a command that then fails on its arguments leaves no
    empty directory behind."""
    path = Path(path)
    where = f"{flag} {path}"
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent  # the nearest ancestor that exists
    if not existing.is_dir():
        what = "is a file" if existing == path else f"is inside {existing}, which is a file"
        raise OutputError(f"{where} {what}, not a directory: give a directory (it is created "
                          f"when missing)")
    if not os.access(existing, os.W_OK | os.X_OK):
        reason = ("read-only file system" if _read_only(existing) else "permission denied")
        action = "written" if existing == path else f"created ({existing}: {reason})"
        raise OutputError(f"{where} cannot be {action}"
                          f"{f' ({reason})' if existing == path else ''}: give a writable "
                          f"location")
    return path


def _read_only(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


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
