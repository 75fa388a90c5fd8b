"""bayespend: Bayesian parameter estimation of driven multi-link physical pendulums."""

__version__ = "0.1.0"

from .data import DegreesWarning, Record, RecordError, read_record, write_record
from .extensions import EXTENSION_NAMES, Extensions
from .forcing import (
    Forcing,
    NoForcing,
    SineWave,
    SquareWave,
    TabulatedTorque,
    forcing_from_dict,
    forcing_from_record,
)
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
from .likelihood import Experiment, LogPosterior
from .fit import FitResult, fit
from .sample import SampleResult, sample
from .workflow import inference_data, sample_from_fit
from .identifiability import Identifiability, analyse
from .residuals import ResidualAnalysis, analyse_residuals
from .discrepancy import Cause, Diagnosis, diagnose
from .chaos import bifurcation_sweep, lyapunov_exponent, poincare_section
from .datasets import real_record, reference_record

__all__ = [
    "BatchSimulationResult",
    "Cause",
    "DegreesWarning",
    "Diagnosis",
    "EXTENSION_NAMES",
    "Experiment",
    "Extensions",
    "FitResult",
    "Forcing",
    "GRAVITY",
    "Identifiability",
    "LogPosterior",
    "NoForcing",
    "PAPER_PARAMS",
    "PARAM_NAMES",
    "Realisability",
    "Record",
    "RecordError",
    "ResidualAnalysis",
    "SampleResult",
    "SimulationResult",
    "SineWave",
    "SquareWave",
    "TabulatedTorque",
    "analyse",
    "analyse_residuals",
    "bifurcation_sweep",
    "check_realisable",
    "constraint_residuals",
    "diagnose",
    "energy",
    "fit",
    "forcing_from_dict",
    "forcing_from_record",
    "inference_data",
    "lyapunov_exponent",
    "n_links_from_params",
    "param_names",
    "params_from_dict",
    "params_to_dict",
    "physical_to_params",
    "poincare_section",
    "read_record",
    "real_record",
    "recoverable_combinations",
    "reference_record",
    "sample",
    "sample_from_fit",
    "simulate",
    "simulate_batch",
    "synthetic_record",
    "write_record",
]
