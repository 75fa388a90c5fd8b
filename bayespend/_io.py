"""Writing files whole or not at all, and their hashes: a leaf every layer may import.

Every file the package writes goes through :func:`atomic_write`, so that an
interrupted run leaves the old file or the new one, never half of one.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_write", "write_json", "file_sha256"]


def _umask() -> int:
    # os.umask sets as it reads; read once, when the package is imported.
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: The process's umask when the package was imported.
_UMASK = _umask()


@contextmanager
def atomic_write(path):
    """A temporary path beside ``path``, renamed to ``path`` when the block ends without error.

    The file gets the mode a plain ``open`` would give it (0666 less the
    umask), not the 0600 of a temporary file, so a lab's shared folder can
    read the results.

    Parameters
    ----------
    path : path-like
        The file to write; its folder must exist.

    Yields
    ------
    pathlib.Path
        Write the whole file there.  It keeps ``path``'s suffix (matplotlib
        and ArviZ choose the format by it) and is removed if the block fails.
    """
    path = Path(path)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.",
                                         suffix=f".partial{path.suffix}")
    os.close(handle)
    temporary = Path(temporary)
    try:
        yield temporary
        os.chmod(temporary, 0o666 & ~_UMASK)
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def write_json(path, data):
    """Write ``data`` as indented JSON through :func:`atomic_write`."""
    with atomic_write(path) as temporary:
        temporary.write_text(json.dumps(data, indent=2) + "\n")


def file_sha256(path) -> str:
    """Hex sha256 of the bytes of the file at ``path``."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
