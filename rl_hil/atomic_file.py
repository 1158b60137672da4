"""Write a file so that a reader sees the old one or the whole new one, never half of it.

A temporary file in the target's folder (same file system), written, flushed to disk, made
readable by others (``mkstemp`` creates 0600; policy files, datasets and reports are meant to be
read), then renamed over the target with ``os.replace``. On any error the temporary file is removed
and the target is untouched.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def write_atomically(path: str | os.PathLike, write: Callable[[IO[Any]], object], *, text: bool = False) -> Path:
    """Call ``write(stream)`` on a temporary file beside ``path``, then rename it to ``path``.

    ``text``: the stream is UTF-8 text, else binary. Creates missing parent folders. Returns the path.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") if text else os.fdopen(fd, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(tmp_name, 0o644)
        os.replace(tmp_name, target)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return target
