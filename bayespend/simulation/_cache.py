"""numba's disk cache of the kernels, kept fresh when the model's compiled terms change (private).

numba keys a cached function on its own source file only (numba PRs 8396
and 9563, to track other files, were not merged).  The kernels
(:mod:`bayespend.simulation._scalar`, ``_lanes``) inline functions of each
other's files, of ``_grid``, ``_terms`` and ``_lane_forms``, and the terms,
drive kinds and codes of :mod:`bayespend.model._compiled`: an edit of one
of those alone would leave the kernels' cached machine code running the old
code, silently.  So the kernels' cache locator is numba's own (the one
numba would pick: in-tree, ``NUMBA_CACHE_DIR`` or user-wide), with a source
stamp that covers all those files.  :func:`register` installs it before
the kernels are decorated.  The locator classes are numba's internals
(numba 0.58 to 0.68 have them, as ``_CacheImpl`` or ``CacheImpl``): where a
numba lacks them, :func:`register` says False and the kernels keep numba's
own stamp.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from numba.core import caching

from ..model import _compiled

_HERE = Path(__file__).resolve().parent
#: The kernels' files: their compiled functions take the locator.
KERNEL_FILES = tuple(_HERE / name for name in
                     ("_grid.py", "_lane_forms.py", "_terms.py", "_scalar.py", "_lanes.py"))
#: The files the kernels inline from, their own and the model's terms: the stamp covers them all.
STAMPED_FILES = KERNEL_FILES + (Path(_compiled.__file__).resolve(),)


def shared_stamp():
    """sha256 of the bytes of every file in :data:`STAMPED_FILES`, in order."""
    digest = hashlib.sha256()
    for path in STAMPED_FILES:
        digest.update(path.read_bytes())
    return digest.hexdigest()


class KernelCacheLocator(getattr(caching, "_CacheLocator", object)):
    """The locator numba would choose for a kernel, its stamp extended by :func:`shared_stamp`."""

    def __init__(self, inner):
        self._inner = inner

    def ensure_cache_path(self):
        self._inner.ensure_cache_path()

    def get_cache_path(self):
        return self._inner.get_cache_path()

    def get_disambiguator(self):
        return self._inner.get_disambiguator()

    def get_source_stamp(self):
        return (self._inner.get_source_stamp(), shared_stamp())

    @classmethod
    def from_function(cls, py_func, py_file):
        if Path(py_file).resolve() not in KERNEL_FILES:
            return None
        for other in _locator_classes():
            if other is not cls:
                inner = other.from_function(py_func, py_file)
                if inner is not None:
                    return cls(inner)
        return None


def _locator_classes():
    """numba's list of locator classes (``CacheImpl`` from numba 0.6x, ``_CacheImpl`` before), or None."""
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    return getattr(impl, "_locator_classes", None)


def register():
    """Put :class:`KernelCacheLocator` first among numba's locators (once); whether it is there."""
    classes = _locator_classes()
    if not isinstance(classes, list) or not issubclass(KernelCacheLocator, getattr(caching, "_CacheLocator", ())):
        return False
    if KernelCacheLocator not in classes:
        classes.insert(0, KernelCacheLocator)
    return True
