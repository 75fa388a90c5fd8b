"""The power of the discrepancy diagnosis, and its false alarms, over many records.

:func:`calibrate_diagnosis` measures how well
:func:`~bayespend.analysis.discrepancy.diagnose` finds a hidden effect: for
every effect and placement of the library and a grid of magnitudes
(:func:`magnitude_grid`), records with the effect hidden are diagnosed
(:func:`diagnosis_task`); :class:`PowerResult` gives the power against
magnitude, the minimal detectable effect at 80 % power, and on clean records
the false-alarm and wrong-name rates.

The records run as tasks of :func:`bayespend.analysis.dask_tasks.map_tasks`
(seeded, stored, resumable).  Its own module: the power of the diagnosis is
one study, simulation-based calibration of the posterior
(:mod:`bayespend.analysis.sbc`) another.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model.parameters import PAPER_PARAMS
from .._io import write_json
from .calibration_records import DEFAULT_DRIVE, record_forcing, record_times
from .dask_tasks import TaskStore, map_tasks, task_seed

__all__ = [
    "DEFAULT_MAGNITUDES",
    "PowerResult",
    "calibrate_diagnosis",
    "diagnosis_task",
    "magnitude_grid",
]

#: Simulator step of the diagnosis study's records: finer than the fits use,
#: so that a fit does not see its own discretisation (as tests/test_discrepancy.py).
GENERATOR_STEP = 0.0025
#: Power at which the minimal detectable effect is read off.
POWER_LEVEL = 0.8
#: A hidden effect that a record of one drive frequency cannot tell from
#: another, which is then the diagnosis's candidate in its place: a clock
#: offset dt of the drive is its phase shift -2 pi freq dt exactly
#: (bayespend.analysis.candidates.candidate_parameters).  Naming the other counts as
#: naming it.
SAME_ON_ONE_DRIVE = {"forcing_delay": "forcing_phase"}
#: Part of every diagnosis task's inputs, so that a store written by older
#: code is not reused: version 1 returned no ``not_told_apart``; version 2
#: ranked a friction by its narrow secant alone and refitted it without
#: continuation.
DIAGNOSIS_TASK_VERSION = 3

#: Magnitude grids of the diagnosis study (low, high, count; geometric) for
#: :data:`REFERENCE_CONDITION`: four magnitudes, each twice the last, from a
#: third of the minimal detectable effect that a first pass (4 records a
#: magnitude, 20 s at 0.1 deg) found to about three times it, so that the
#: 80 % crossing lies inside.  Keys may also be one placement
#: (``"joint_stiffness[1]"``), which then has its own grid: gravity absorbs
#: most of a stiffness in joint 1.
DEFAULT_MAGNITUDES = {
    "coulomb_friction": (0.0035, 0.028, 4),   # N m
    "quadratic_drag": (0.0003, 0.0024, 4),    # kg m^2
    "joint_stiffness": (0.012, 0.096, 4),     # N m / rad
    "joint_stiffness[1]": (0.2, 1.6, 4),
    "stribeck_friction": (0.02, 0.16, 4),     # N m
    "torque_bias": (0.0007, 0.0056, 4),       # N m
    "forcing_lag": (0.0002, 0.0016, 4),       # s
    "forcing_phase": (0.0005, 0.004, 4),      # rad
    "forcing_delay": (0.00015, 0.0012, 4),    # s
    "sensor_offset": (0.0002, 0.0016, 4),     # rad
    "sensor_gain": (0.012, 0.096, 4),         # relative
}
#: (duration s, noise deg) the default grids are set for.  At another length
#: and noise they are scaled by (noise / 0.1) sqrt(20 / duration): a small
#: effect's signal-to-noise grows as its magnitude times sqrt(samples) over
#: the noise sd, so the detectable magnitude moves that way.
REFERENCE_CONDITION = (20.0, 0.1)


def magnitude_grid(parameter: str, magnitudes=None, *, duration=REFERENCE_CONDITION[0],
                   noise_deg=REFERENCE_CONDITION[1]) -> list[float]:
    """Magnitudes tried for one extension coefficient (``"coulomb_friction[2]"``).

    ``magnitudes`` maps an effect or one placement to a list of values or to
    ``(low, high, count)`` (geometric), used as given.  :data:`DEFAULT_MAGNITUDES`
    fills the rest, scaled from :data:`REFERENCE_CONDITION` to ``duration``
    (s) and ``noise_deg``; an effect in neither gets a decade of multiples
    of its score-test step.
    """
    from ..model.extensions import get_effect

    effect = parameter.split("[")[0]
    given = magnitudes or {}
    scale = 1.0
    if parameter in given:
        spec = given[parameter]
    elif effect in given:
        spec = given[effect]  # the user's grid for the effect replaces a default placement grid
    else:
        spec = DEFAULT_MAGNITUDES.get(parameter, DEFAULT_MAGNITUDES.get(effect))
        scale = (noise_deg / REFERENCE_CONDITION[1]) * math.sqrt(REFERENCE_CONDITION[0] / duration)
    if spec is None:
        step = get_effect(effect).secant_step
        spec = (step / 2, 10 * step, 5)
    if isinstance(spec, tuple) and len(spec) == 3 and float(spec[2]).is_integer():
        low, high, count = spec
        values = np.geomspace(low, high, int(count))
    else:
        values = np.atleast_1d(np.asarray(spec, dtype=float))
    if not np.all(np.isfinite(values) & (values > 0)):
        raise ValueError(f"magnitudes of {parameter} must be positive, got {spec!r}")
    return [float(f"{v:.4g}") for v in scale * values]


def diagnosis_task(payload: dict) -> dict:
    """One record of the power study: hide an effect (or none), diagnose, say what was named.

    Parameters
    ----------
    payload : dict
        ``seed``, ``parameter`` (``"coulomb_friction[2]"``, or None for a
        clean record), ``magnitude``, ``duration``, ``dt``, ``noise_deg``,
        ``forcing``, ``candidates`` (None: every one).

    Returns
    -------
    dict
        ``value`` hidden (signed), ``detected`` (the baseline shows a
        discrepancy), ``named`` (the parameter named, or None),
        ``not_told_apart`` (the named cause's alternatives that trail it by
        under :data:`~bayespend.analysis.refit.DECISIVE_BIC`: the record cannot
        tell them from it, as ``forcing_phase`` and ``forcing_delay`` on one
        periodic drive), ``unexplained``, and the hidden parameter's place in
        the ranking (``truth_rank``, 1-based, or None) and its
        ``truth_delta_bic``.
    """
    from .discrepancy import diagnose
    from .refit import DECISIVE_BIC
    from ..model.extensions import get_effect, parse_extension_parameter
    from ..inference.experiment import Experiment
    from ..inference.likelihood import LogPosterior
    from ..simulation.synthetic import synthetic_record

    rng = np.random.default_rng(payload["seed"])
    forcing = record_forcing(payload["forcing"])
    times = record_times(payload["duration"], payload["dt"])
    parameter = payload["parameter"]
    extensions, value = {}, 0.0
    if parameter is not None:
        effect, index = parse_extension_parameter(parameter, 3)
        value = float(payload["magnitude"])
        if not get_effect(effect).non_negative:
            value *= float(rng.choice([-1.0, 1.0]))  # either sign, as a real rig may have it
        extensions = {effect: value if index is None
                      else [value if i == index else 0.0 for i in range(3)]}
    record = synthetic_record(PAPER_PARAMS, forcing, times, noise_sd=np.deg2rad(payload["noise_deg"]),
                              seed=int(rng.integers(2**32)), extensions=extensions,
                              max_step=GENERATOR_STEP)
    lp = LogPosterior(Experiment(record, forcing), start=PAPER_PARAMS)
    try:
        d = diagnose(lp, start=PAPER_PARAMS, candidates=payload.get("candidates"),
                     seed=int(rng.integers(2**32)))
    except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
        return {"value": value, "error": f"{type(exc).__name__}: {exc}"}
    named = d.named_cause
    ranking = [c.parameter for c in d.ranked]
    truth = next((c for c in d.ranked if c.parameter == parameter), None)
    return {"value": value, "detected": bool(d.discrepancy_detected),
            "named": None if named is None else next(iter(named["parameters"]), named["effect"]),
            "not_told_apart": [] if named is None else
            [other for other, behind in named["alternatives"].items() if behind < DECISIVE_BIC],
            "unexplained": bool(d.unexplained),
            "truth_rank": None if truth is None else ranking.index(parameter) + 1,
            "truth_delta_bic": None if truth is None or truth.delta_bic is None
            else float(truth.delta_bic)}


def _crossing(magnitudes, power, level):
    """Smallest magnitude at which the power curve reaches ``level``, linear in log magnitude.

    None when it never does; the lowest magnitude when it already does there.
    """
    magnitudes, power = np.asarray(magnitudes, float), np.asarray(power, float)
    above = np.flatnonzero(power >= level)
    if above.size == 0:
        return None
    k = above[0]
    if k == 0:
        return float(magnitudes[0])
    x0, x1 = np.log(magnitudes[k - 1]), np.log(magnitudes[k])
    y0, y1 = power[k - 1], power[k]
    return float(np.exp(x0 + (level - y0) / (y1 - y0) * (x1 - x0)))


def _wilson(k, n, z=1.96):
    """95 % Wilson interval of a rate of ``k`` in ``n``."""
    if n == 0:
        return [None, None]
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [max(0.0, centre - half), min(1.0, centre + half)]


@dataclass
class PowerResult:
    """The power of the diagnosis, per record length, noise, effect and placement.

    Attributes
    ----------
    cells : list of dict
        One per (duration, noise_deg, parameter, magnitude): ``n``,
        ``named_right`` (the hidden parameter named), ``named_equivalent``
        (another named, with the hidden one among the alternatives the record
        cannot tell from it, or its stand-in of :data:`SAME_ON_ONE_DRIVE`),
        ``named_wrong`` (another named, the hidden one
        decisively worse or not a rival), ``detected`` (a discrepancy seen),
        ``power`` (right or equivalent), ``exact_power`` (right), the other
        rates, and ``errors``.
    clean : list of dict
        One per (duration, noise_deg): ``n``, ``false_alarms`` (a
        discrepancy seen), ``wrong_names`` (a cause named), rates with 95 %
        Wilson intervals, ``errors``.
    settings : dict
    """

    cells: list
    clean: list
    settings: dict

    def curves(self) -> list[dict]:
        """Power curves: one per (duration, noise_deg, parameter), magnitudes ascending.

        Each has ``magnitudes``, ``power`` (the hidden parameter named),
        ``detection`` (a discrepancy seen), ``n`` and ``mde`` / ``mde_detect``:
        the magnitude at :data:`POWER_LEVEL` of each, interpolated linearly in
        log magnitude, None when the grid never reaches it.
        """
        groups = {}
        for cell in self.cells:
            groups.setdefault((cell["duration"], cell["noise_deg"], cell["parameter"]), []).append(cell)
        out = []
        for (duration, noise, parameter), cells in groups.items():
            cells = sorted(cells, key=lambda c: c["magnitude"])
            magnitudes = [c["magnitude"] for c in cells]
            power = [c["power"] for c in cells]
            detection = [c["detection_rate"] for c in cells]
            out.append({"duration": duration, "noise_deg": noise, "parameter": parameter,
                        "effect": parameter.split("[")[0], "magnitudes": magnitudes,
                        "power": power, "detection": detection, "n": [c["n"] for c in cells],
                        "exact_power": [c["exact_power"] for c in cells],
                        "wrong_name_rate": [c["wrong_name_rate"] for c in cells],
                        "mde": _crossing(magnitudes, power, POWER_LEVEL),
                        "mde_detect": _crossing(magnitudes, detection, POWER_LEVEL)})
        return out

    def to_dict(self) -> dict:
        """The contents of ``power.json``."""
        return {"settings": self.settings, "clean": self.clean, "curves": self.curves(),
                "cells": self.cells}

    def save(self, path):
        """Write :meth:`to_dict` as JSON (atomically)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path) -> "PowerResult":
        """Read what :meth:`save` wrote."""
        data = json.loads(Path(path).read_text())
        return cls(cells=data["cells"], clean=data["clean"], settings=data["settings"])

    @classmethod
    def from_results(cls, results: dict, cells_of: dict, settings: dict) -> "PowerResult":
        """Tally the diagnosis tasks' results into cells.

        Parameters
        ----------
        results : dict
            Task key -> what :func:`diagnosis_task` returned.
        cells_of : dict
            Task key -> ``(duration, noise_deg, parameter, magnitude)``;
            ``parameter`` None for a clean record.
        settings : dict
        """
        tallies = {}
        for key, result in results.items():
            cell = cells_of[key]
            t = tallies.setdefault(cell, {"n": 0, "named_right": 0, "named_equivalent": 0,
                                          "named_wrong": 0, "detected": 0, "errors": 0})
            if "error" in result:
                t["errors"] += 1
                continue
            t["n"] += 1
            t["detected"] += int(result["detected"])
            if result["named"] is not None:
                if result["named"] == cell[2]:
                    t["named_right"] += 1
                elif (cell[2] in result["not_told_apart"]
                      or result["named"] == SAME_ON_ONE_DRIVE.get(cell[2])):
                    t["named_equivalent"] += 1
                else:
                    t["named_wrong"] += 1
        cells, clean = [], []
        for (duration, noise, parameter, magnitude), t in tallies.items():
            n = max(t["n"], 1)
            if parameter is None:
                clean.append({"duration": duration, "noise_deg": noise, "n": t["n"],
                              "false_alarms": t["detected"], "wrong_names": t["named_wrong"],
                              "false_alarm_rate": t["detected"] / n,
                              "false_alarm_interval": _wilson(t["detected"], t["n"]),
                              "wrong_name_rate": t["named_wrong"] / n,
                              "wrong_name_interval": _wilson(t["named_wrong"], t["n"]),
                              "errors": t["errors"]})
            else:
                cells.append({"duration": duration, "noise_deg": noise, "parameter": parameter,
                              "magnitude": magnitude, **t,
                              "power": (t["named_right"] + t["named_equivalent"]) / n,
                              "exact_power": t["named_right"] / n,
                              "detection_rate": t["detected"] / n,
                              "wrong_name_rate": t["named_wrong"] / n})
        return cls(cells=cells, clean=clean, settings=settings)

    def mde_table(self) -> list[str]:
        """Minimal detectable effects as Markdown table rows, one per parameter."""
        curves = self.curves()
        configs = sorted({(c["duration"], c["noise_deg"]) for c in curves})
        lines = ["| coefficient | " + " | ".join(f"{d:g} s, {n:g} deg" for d, n in configs) + " |",
                 "|---" * (len(configs) + 1) + "|"]
        by = {(c["parameter"], c["duration"], c["noise_deg"]): c for c in curves}
        for parameter in dict.fromkeys(c["parameter"] for c in curves):
            row = []
            for d, n in configs:
                c = by.get((parameter, d, n))
                if c is None:
                    row.append("")
                elif c["mde"] is None:
                    row.append(f"> {max(c['magnitudes']):.3g}")
                elif c["power"][0] >= POWER_LEVEL:  # found at the grid's lowest magnitude
                    row.append(f"≤ {min(c['magnitudes']):.3g}")
                else:
                    row.append(f"{c['mde']:.3g}")
            lines.append(f"| {parameter} | " + " | ".join(row) + " |")
        return lines


def calibrate_diagnosis(*, effects=None, placements=None, magnitudes=None, durations=(20.0,),
                        noise_degs=(0.1,), n_datasets=20, n_clean=100, dt=0.01, drive=None,
                        candidates=None, seed=0, out=None, scheduler=None, n_workers=None,
                        progress=True, stored_only=False) -> PowerResult:
    """The power of the diagnosis against effect size, and its false alarms.

    Every record is the reference rig under ``drive`` (the reference square
    drive at 0.6 Hz by default), generated at a finer step than the fits use,
    with white noise; the diagnosis starts at the reference values.

    Parameters
    ----------
    effects : sequence of str, optional
        Extensions to hide; every registered one but the start errors by
        default (the records start at rest).
    placements : sequence of str, optional
        Coefficients to hide (``"coulomb_friction[2]"``); every placement of
        ``effects`` by default.
    magnitudes : dict, optional
        Effect or coefficient -> list of magnitudes or ``(low, high, count)``
        (see :func:`magnitude_grid`), used at every length and noise; the
        default grids are scaled to each.  A signed effect is hidden with
        either sign at random.
    durations : sequence of float
        Record lengths (s).
    noise_degs : sequence of float
        Noise sds (degrees).
    n_datasets : int
        Records per (duration, noise, coefficient, magnitude).
    n_clean : int
        Clean records per (duration, noise).
    dt : float
        Sampling interval (s).
    drive : dict, optional
        ``Forcing.to_dict()`` of the drive.
    candidates : sequence of str, optional
        The diagnosis's candidates; every one by default.
    seed : int
        Base seed; a task's seed comes from its key, which names the
        duration, noise, coefficient, magnitude and dataset, so a grid can
        grow without changing the tasks already run.
    out : path-like, optional
        Folder: ``tasks/`` (one file per record, reused on a rerun).
    scheduler, n_workers, progress, stored_only
        As :func:`~bayespend.analysis.dask_tasks.map_tasks` takes them;
        ``stored_only`` counts the records finished so far in ``out`` and runs
        nothing.

    Returns
    -------
    PowerResult
    """
    from ..model.extensions import EXTENSION_NAMES, extension_parameters, get_effect

    for name, value in (("n_datasets", n_datasets), ("n_clean", n_clean)):
        if int(value) != value or value < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    # The study's records start at rest, a start known exactly: no start errors.
    effects = ([name for name in EXTENSION_NAMES if get_effect(name).placed_on != "start"]
               if effects is None else list(effects))
    for effect in effects:
        get_effect(effect)
    drive = dict(DEFAULT_DRIVE if drive is None else drive)
    record_forcing(drive)
    parameters = extension_parameters(3, effects) if placements is None else list(placements)
    durations = [float(d) for d in np.atleast_1d(durations)]
    noise_degs = [float(n) for n in np.atleast_1d(noise_degs)]
    if not all(d > 0 for d in durations) or not all(n > 0 for n in noise_degs):
        raise ValueError("durations and noise levels must be positive")
    candidates = None if candidates is None else list(candidates)
    tasks, cells_of, grids_of = {}, {}, {}
    for duration in durations:
        for noise in noise_degs:
            common = {"duration": duration, "dt": float(dt), "noise_deg": noise, "forcing": drive,
                      "candidates": candidates, "version": DIAGNOSIS_TASK_VERSION}
            prefix = f"T{duration:g}-n{noise:g}"
            grids = {parameter: magnitude_grid(parameter, magnitudes, duration=duration,
                                               noise_deg=noise) for parameter in parameters}
            grids_of[prefix] = grids
            for i in range(int(n_clean)):
                key = f"{prefix}-clean-{i}"
                tasks[key] = {**common, "parameter": None, "magnitude": 0.0,
                              "seed": task_seed(seed, key)}
                cells_of[key] = (duration, noise, None, 0.0)
            for parameter, grid in grids.items():
                for magnitude in grid:
                    for i in range(int(n_datasets)):
                        key = f"{prefix}-{parameter}@{magnitude:g}-{i}"
                        tasks[key] = {**common, "parameter": parameter, "magnitude": magnitude,
                                      "seed": task_seed(seed, key)}
                        cells_of[key] = (duration, noise, parameter, magnitude)
    store = None if out is None else TaskStore(Path(out) / "tasks")
    done = map_tasks(diagnosis_task, tasks, scheduler=scheduler, store=store, progress=progress,
                     n_workers=n_workers, desc="diagnosis", stored_only=stored_only)
    settings = {"effects": effects, "parameters": parameters, "magnitudes": grids_of,
                "durations": durations, "noise_degs": noise_degs, "n_datasets": int(n_datasets),
                "n_clean": int(n_clean), "dt": float(dt), "drive": drive, "candidates": candidates,
                "generator_step": GENERATOR_STEP, "seed": int(seed), "power_level": POWER_LEVEL,
                "ran": len(done.ran), "reused": len(done.reused),
                "task_seconds_mean": (float(np.mean(list(done.seconds.values())))
                                      if done.seconds else None)}
    return PowerResult.from_results(done.results, cells_of, settings)
