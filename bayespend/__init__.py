"""bayespend: Bayesian parameter estimation of driven multi-link physical pendulums."""

__version__ = "0.1.0"

from .data.record import Record, RecordError, write_record
from .data.record_reader import DegreesWarning, TimeUnitWarning, read_record
from .model.extensions import EXTENSION_NAMES, Effect, Extensions
from .model.forcing import (
    Forcing,
    NoForcing,
    PeriodicDrive,
    SineWave,
    SquareWave,
    TabulatedTorque,
    forcing_from_dict,
    forcing_from_record,
)
from .model.parameters import (
    GRAVITY,
    PAPER_PARAMS,
    PARAM_NAMES,
    Realisability,
    check_realisable,
    constraint_residuals,
    energy,
    mass_matrix_definite,
    n_links_from_params,
    param_names,
    params_from_dict,
    params_to_dict,
    physical_to_params,
    recoverable_combinations,
)
from .simulation.simulate import BatchSimulationResult, SimulationResult, simulate, simulate_batch
from .simulation.synthetic import synthetic_record
from .inference.noise import NoiseModel
from .inference.smoothing import StillRecordError
from .inference.start import StartEstimate, StartWarning, start_from_data
from .inference.experiment import Experiment
from .inference.likelihood import FixedOutsidePriorError, LogPosterior
from .inference.fit import FitResult, UnfittableError, fit
from .inference.saved_model import ModelFileError, SavedModel, load_model
from .inference.prediction import Prediction, predict
from .inference.start_search import StartSearch, equation_error_start, search_start
from .sampling.sample import SampleResult, sample
from .sampling.workflow import inference_data, sample_from_fit
from .app.posterior_settings import PosteriorSettings, posterior_from_settings
from .app.rundir import RunFolder, RunFolderError
from .analysis.identifiability import Identifiability, analyse
from .analysis.residuals import ResidualAnalysis, analyse_residuals
from .analysis.diagnosis import Cause, Diagnosis
from .analysis.discrepancy import diagnose
from .analysis.candidate_runs import Candidate
from .analysis.design import Design, Score, design
from .simulation.chaos import bifurcation_sweep, lyapunov_exponent, poincare_section
from .data.datasets import data_path, real_record, reference_record

__all__ = [
    "BatchSimulationResult",
    "Candidate",
    "Cause",
    "DegreesWarning",
    "Design",
    "Diagnosis",
    "EXTENSION_NAMES",
    "Effect",
    "Experiment",
    "Extensions",
    "FitResult",
    "FixedOutsidePriorError",
    "Forcing",
    "GRAVITY",
    "Identifiability",
    "LogPosterior",
    "ModelFileError",
    "NoForcing",
    "NoiseModel",
    "PAPER_PARAMS",
    "PARAM_NAMES",
    "PeriodicDrive",
    "PosteriorSettings",
    "Prediction",
    "Realisability",
    "Record",
    "RecordError",
    "ResidualAnalysis",
    "RunFolder",
    "RunFolderError",
    "SampleResult",
    "SavedModel",
    "Score",
    "SimulationResult",
    "SineWave",
    "SquareWave",
    "StartEstimate",
    "StartSearch",
    "StartWarning",
    "StillRecordError",
    "TabulatedTorque",
    "TimeUnitWarning",
    "UnfittableError",
    "analyse",
    "analyse_residuals",
    "bifurcation_sweep",
    "check_realisable",
    "constraint_residuals",
    "design",
    "diagnose",
    "energy",
    "equation_error_start",
    "fit",
    "forcing_from_dict",
    "forcing_from_record",
    "inference_data",
    "load_model",
    "lyapunov_exponent",
    "mass_matrix_definite",
    "n_links_from_params",
    "param_names",
    "params_from_dict",
    "params_to_dict",
    "physical_to_params",
    "poincare_section",
    "predict",
    "posterior_from_settings",
    "read_record",
    "data_path",
    "real_record",
    "recoverable_combinations",
    "reference_record",
    "sample",
    "sample_from_fit",
    "search_start",
    "simulate",
    "simulate_batch",
    "start_from_data",
    "synthetic_record",
    "write_record",
]
