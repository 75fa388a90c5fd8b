"""Writing files whole or not at all, never over a user's, and their hashes: a leaf every layer may import.

Every file the package writes goes through :func:`atomic_write`, so that an
interrupted run leaves the old file or the new one, never half of one.

A folder bayespend writes results into (a run folder, :mod:`bayespend.app.rundir`)
holds a manifest, :data:`MANIFEST`: the names of the files and folders
bayespend wrote there.  :func:`atomic_write` adds a name to it before the
file is written, and refuses to replace a file the manifest of its folder
does not list (:class:`ForeignFileError`): a file bayespend did not write is
never replaced.  A folder without a manifest is not checked.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["MANIFEST", "ForeignFileError", "atomic_write", "file_sha256", "is_transient",
           "make_folder", "read_manifest", "remove_partial_files", "write_json", "write_manifest"]

#: The manifest of a folder: a JSON list of the names bayespend wrote there.
MANIFEST = ".bayespend-files.json"


class ForeignFileError(FileExistsError):
    """A file (or folder) that bayespend did not write is in the way: it is not replaced."""

    def __init__(self, path):
        super().__init__(f"{path} was not written by bayespend: it is not replaced; move it "
                         "away, or write into another folder")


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
    _claim(path)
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


def read_manifest(folder) -> set | None:
    """The names the manifest of ``folder`` lists; None for a folder without one.

    Raises
    ------
    ValueError
        The manifest is damaged.
    """
    manifest = Path(folder) / MANIFEST
    try:
        names = json.loads(manifest.read_text())
    except FileNotFoundError:
        return None
    except (json.JSONDecodeError, UnicodeDecodeError):
        names = None
    if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
        raise ValueError(f"{manifest} is damaged: it does not say which files bayespend "
                         "wrote; move the folder's files elsewhere")
    return set(names)


def write_manifest(folder, names):
    """Write the manifest of ``folder``: ``names`` are bayespend's (whole, then renamed)."""
    manifest = Path(folder) / MANIFEST
    handle, temporary = tempfile.mkstemp(dir=folder, prefix=_partial_prefix(manifest),
                                         suffix=_partial_suffix(manifest))
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(json.dumps(sorted(names), indent=0) + "\n")
        os.chmod(temporary, 0o666 & ~_UMASK)
        os.replace(temporary, manifest)
    finally:
        Path(temporary).unlink(missing_ok=True)


def _claim(path):
    """Add ``path`` to its folder's manifest before it is written; refuse a file that is not bayespend's."""
    names = read_manifest(path.parent)
    if names is None or path.name in names:
        return
    if os.path.lexists(path):
        raise ForeignFileError(path)
    write_manifest(path.parent, names | {path.name})


def make_folder(path):
    """Create the folder ``path`` for bayespend's files, with a manifest of its own.

    In a folder with a manifest, the new folder's name is added to it; an
    existing folder there that the manifest does not list is refused.  An
    existing folder is otherwise used as it is.

    Raises
    ------
    ForeignFileError
        ``path`` exists, unlisted, in a folder with a manifest.
    """
    path = Path(path)
    if path.is_dir():
        names = read_manifest(path.parent)
        if names is not None and path.name not in names:
            raise ForeignFileError(path)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    _claim(path)
    path.mkdir()
    write_manifest(path, ())


def is_transient(name) -> bool:
    """Whether ``name`` in a folder is bayespend's bookkeeping: its manifest, a lock, a temporary file."""
    return name == MANIFEST or (name.startswith(".") and (name.endswith(".lock")
                                                          or ".partial" in name))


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
