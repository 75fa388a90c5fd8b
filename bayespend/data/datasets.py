"""The records shipped with bayespend (the repository's ``data/`` folder).

``data/README.md`` gives each file's provenance and licence.  The folder is
installed as the package ``bayespend._data``, so the records are found after
``pip install .`` as well as in a checkout.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .record import Record
from .record_reader import read_record

__all__ = ["REAL_RECORDS", "REFERENCE_FREQUENCIES", "data_path", "real_record", "reference_record",
           "shipped_files"]

#: Drive frequencies (Hz) of the synthetic stand-in for the reference experiment.
REFERENCE_FREQUENCIES = (0.4, 0.6, 0.8)
#: Real free-swing recordings, by number of links.
REAL_RECORDS = {1: "single_free_swing.csv", 2: "double_free_swing.csv", 3: "triple_free_swing.csv"}


def _data_folder() -> Path:
    try:
        return Path(str(resources.files("bayespend._data")))
    except ModuleNotFoundError:
        # Imported from a checkout (python -m pytest in the repository puts
        # the source tree first), where data/ sits next to the package.
        return Path(__file__).resolve().parents[2] / "data"


def shipped_files() -> list[str]:
    """The shipped records, by the names :func:`data_path` takes (``"reference/reference_0.4Hz.csv"``, ...)."""
    folder = _data_folder()
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*.csv"))


def data_path(relative: str) -> Path:
    """Path of a shipped file, e.g. ``"reference/reference_0.6Hz.csv"``, wherever bayespend is installed."""
    folder = _data_folder()
    path = folder / relative
    if not path.is_file():
        raise FileNotFoundError(f"no shipped data file {relative!r} (looked in {path.parent})")
    return path


def reference_record(freq: float) -> Record:
    """The synthetic stand-in record of the reference experiment at ``freq`` Hz."""
    if not any(abs(freq - f) < 1e-9 for f in REFERENCE_FREQUENCIES):
        raise ValueError(f"the stand-in exists at {REFERENCE_FREQUENCIES} Hz, not {freq!r}")
    return read_record(data_path(f"reference/reference_{freq:.1f}Hz.csv"))


def real_record(n_links: int = 3) -> Record:
    """A real free-swing recording of a ``n_links`` pendulum (MultiArm-Pendulum data)."""
    if n_links not in REAL_RECORDS:
        raise ValueError(f"real recordings exist for {sorted(REAL_RECORDS)} links, not {n_links!r}")
    return read_record(data_path(f"real/multiarm/{REAL_RECORDS[n_links]}"))
