"""bayespend: Bayesian parameter estimation of driven multi-link physical pendulums."""

from .data import DegreesWarning, Record, RecordError, read_record, write_record
from .extensions import EXTENSION_NAMES, Extensions
from .forcing import Forcing, NoForcing, SineWave, SquareWave, TabulatedTorque, forcing_from_dict
from .model import (
    GRAVITY,
    PAPER_PARAMS,
    PARAM_NAMES,
    Realisability,
    check_realisable,
    constraint_residuals,
    energy,
    n_links_from_params,
    param_names,
    params_from_dict,
    params_to_dict,
    physical_to_params,
    recoverable_combinations,
)
from .simulate import BatchSimulationResult, SimulationResult, simulate, simulate_batch
from .synthetic import synthetic_record

__version__ = "0.1.0"

__all__ = [
    "BatchSimulationResult",
    "DegreesWarning",
    "EXTENSION_NAMES",
    "Extensions",
    "Forcing",
    "GRAVITY",
    "NoForcing",
    "PAPER_PARAMS",
    "PARAM_NAMES",
    "Realisability",
    "Record",
    "RecordError",
    "SimulationResult",
    "SineWave",
    "SquareWave",
    "TabulatedTorque",
    "check_realisable",
    "constraint_residuals",
    "energy",
    "forcing_from_dict",
    "n_links_from_params",
    "param_names",
    "params_from_dict",
    "params_to_dict",
    "physical_to_params",
    "read_record",
    "recoverable_combinations",
    "simulate",
    "simulate_batch",
    "synthetic_record",
    "write_record",
]
