"""Files that are written once and never overwritten: a temporary name, then a hard link into place."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import MixtuneError

__all__ = ["umask", "write_atomic"]


def umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``path`` under a temporary name and rename it into place; an existing file is refused."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.chmod(tmp, 0o666 & ~umask())
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.link(tmp, path)  # fails if the file exists: never overwrite
    except FileExistsError:
        raise MixtuneError(f"{path} already exists; choose another --out (files are never overwritten)") from None
    finally:
        os.unlink(tmp)
