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

__all__ = ["atomic_write", "file_sha256", "remove_partial_files", "write_json"]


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
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=_partial_prefix(path),
                                         suffix=_partial_suffix(path))
    os.close(handle)
    temporary = Path(temporary)
    try:
        yield temporary
        os.chmod(temporary, 0o666 & ~_UMASK)
        os.replace(temporary, path)
    except OSError as exc:
        # A full disk names no file, or the temporary one: name the file being written.
        if exc.errno is None or exc.filename not in (None, str(temporary)):
            raise
        raise OSError(exc.errno, exc.strerror, str(path)) from exc
    finally:
        temporary.unlink(missing_ok=True)


def _partial_prefix(path):
    return f".{path.stem}."


def _partial_suffix(path):
    return f".partial{path.suffix}"


def remove_partial_files(path):
    """Remove the temporary files of :func:`atomic_write` that a killed writer of ``path`` left.

    Call it only while no other process writes ``path`` (under its writer's lock).
    """
    path = Path(path)
    prefix, suffix = _partial_prefix(path), _partial_suffix(path)
    for name in os.listdir(path.parent):
        if name.startswith(prefix) and name.endswith(suffix):
            (path.parent / name).unlink(missing_ok=True)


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
