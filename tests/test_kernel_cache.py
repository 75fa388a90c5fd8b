"""The kernels' disk cache goes stale with the model's compiled terms, not only with its own file.

numba stamps a cached function with its own source file; the kernels inline
the terms of ``bayespend/model/_compiled.py``, so an edit there alone would
otherwise leave them running the old terms (``bayespend.simulation._cache``).
"""

import shutil

from bayespend.model import _compiled
from bayespend.simulation import _cache, _lanes, _scalar


def test_the_kernels_are_cached_through_the_locator_that_covers_the_terms():
    for kernel in (_scalar.integrate, _lanes.integrate_lanes):
        locator = kernel._cache._impl._locator
        assert isinstance(locator, _cache.KernelCacheLocator)
        # numba's own choice stays underneath: the same folder as without it.
        assert locator.get_cache_path() == locator._inner.get_cache_path()
    # The terms' own functions keep numba's plain stamp: they inline nothing from elsewhere.
    assert not isinstance(_compiled.torque_bias_term._cache._impl._locator, _cache.KernelCacheLocator)


def test_an_edit_of_the_terms_alone_changes_the_kernels_stamp(tmp_path, monkeypatch):
    locator = _scalar.integrate._cache._impl._locator
    copies = []
    for path in _cache.STAMPED_FILES:
        copies.append(tmp_path / path.name)
        shutil.copy(path, copies[-1])
    monkeypatch.setattr(_cache, "STAMPED_FILES", tuple(copies))
    before = locator.get_source_stamp()
    assert before == locator.get_source_stamp()  # stable while nothing changes
    terms = tmp_path / "_compiled.py"
    edited = terms.read_text().replace("return -coef * w * abs(w)", "return -2.0 * coef * w * abs(w)")
    assert edited != terms.read_text()
    terms.write_text(edited)
    after = locator.get_source_stamp()
    assert after != before and after[0] == before[0]  # the kernel's own file did not change


def test_registering_twice_installs_one_locator():
    assert _cache.register() and _cache.register()
    assert _cache._locator_classes().count(_cache.KernelCacheLocator) == 1
