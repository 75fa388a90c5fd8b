"""Command-line interface: a thin shell over the library.

Every sub-command parses its flags, calls the public functions (the run
folders are :mod:`bayespend.app.rundir`'s) and prints what they did.  All flags
and inputs are checked before anything is computed or written.  Bad input
ends with one line on stderr and exit code 2, never a traceback; warnings
are one line each.  A result written but not one the command calls good
(a failed or poor fit, say) ends with its own code
(:data:`bayespend.app.exit_codes.EXIT_CODES`).

This module is the parser (:func:`build_parser`, one ``_add_NAME_command``
per sub-command) and the entry point (:func:`main`); what each command does
is :mod:`bayespend.app.commands`, the parsing of flag values
:mod:`bayespend.app.cli_flags`.
"""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from contextlib import contextmanager, nullcontext
from pathlib import Path

from .. import __version__
from ..data.record import MAX_RECORD_BYTES, RecordError, escape_control
from ..model.parameters import param_names
from .cli_flags import DRIVE_DEFAULTS, positive_float, positive_int, seed_value
from .commands import (
    cmd_calibrate_diagnosis,
    cmd_calibrate_posterior,
    cmd_convert,
    cmd_demo,
    cmd_diagnose,
    cmd_fit,
    cmd_data,
    cmd_inspect,
    cmd_report,
    cmd_sample,
    cmd_simulate,
    cmd_start,
    cmd_sweep,
)
from .exit_codes import EXIT_CODES, CLIError, error_words
from .model_commands import cmd_compare, cmd_design, cmd_predict
from .rundir import RunFolder

__all__ = ["build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors on one line (the usage is in ``--help``)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


#: Options whose value may start with '-' and a digit (``--y0 -0.5,0,0,0,0,0``);
#: argparse would take such a value for an option.  Filled by :func:`_number_option`.
_NUMBER_OPTIONS = set()
_NEGATIVE_NUMBER = re.compile(r"^-\.?\d")


def _number_option(parser, flag, **options):
    """``parser.add_argument(flag, ...)`` for a value that may be a negative number."""
    _NUMBER_OPTIONS.add(flag)
    parser.add_argument(flag, **options)


def _join_negative_values(argv):
    """``--flag -0.5,...`` as ``--flag=-0.5,...`` for the options of :data:`_NUMBER_OPTIONS`."""
    out = []
    i = 0
    while i < len(argv):
        if argv[i] in _NUMBER_OPTIONS and i + 1 < len(argv) and _NEGATIVE_NUMBER.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


# --------------------------------------------------------------------------
# Options shared by several commands
# --------------------------------------------------------------------------


def _add_forcing_args(parser, *, records=False):
    """``--forcing``, ``--q``, ``--freq`` and ``--phase``: of ``simulate``, or of the records."""
    if records:
        parser.add_argument(
            "--forcing", choices=["record", "square", "sine", "none", "column"],
            help="drive torque in joint 1: record: each record's own, from its tau columns or "
                 "its '# forcing:' line; q*sign(sin(2 pi freq t + phase)), q*sin(...), none "
                 "(free swing), or the record's tau columns (default: record; square when "
                 "--q, --freq or --phase is given)")
        drive_default = dict.fromkeys(DRIVE_DEFAULTS)
        # Given alone, a drive flag makes the drive square: the others then
        # take these values, not the record's.
        given = (" (of a square or sine drive; without it, the record's own drive, or {} "
                 "when another drive flag is given)")
    else:
        parser.add_argument("--forcing", choices=["square", "sine", "none"], default="square",
                            help="drive torque in joint 1: q*sign(sin(2 pi freq t + phase)), "
                                 "q*sin(...), none (free swing) (default: square)")
        drive_default = DRIVE_DEFAULTS
        given = " (default: {})"
    _number_option(parser, "--q", type=float, default=drive_default["q"],
                   help="amplitude, N m" + given.format(DRIVE_DEFAULTS["q"]))
    _number_option(parser, "--freq", default=drive_default["freq"],
                   help="frequency, Hz" + given.format(DRIVE_DEFAULTS["freq"])
                        + ("; one per record, comma-separated, for records driven at "
                           "different frequencies" if records else ""))
    _number_option(parser, "--phase", type=float, default=drive_default["phase"],
                   help="initial phase, rad" + given.format(DRIVE_DEFAULTS["phase"]))


def _add_extension_args(p, *, confirm=False):
    """``--free`` and ``--extensions``; with ``confirm``, as a report checks them."""
    check = " (checked against the run's: a report never changes the model)" if confirm else ""
    p.add_argument("--free", metavar="NAME,...|DIR",
                   help="model extensions to estimate, e.g. coulomb_friction[2],forcing_lag "
                        "(an effect without brackets: every joint, link or channel), or the "
                        "folder of a run whose model.json names them (a diagnosis's)" + check)
    p.add_argument("--extensions", metavar="NAME=VALUE,...",
                   help="model extensions held at given values, e.g. coulomb_friction[2]=0.01"
                        + check)


def _add_max_record_arg(p):
    """``--max-record-mb``, of every command that reads records."""
    p.add_argument("--max-record-mb", type=positive_float, default=MAX_RECORD_BYTES / 1e6,
                   metavar="MB",
                   help=f"largest record file read, MB (default: {MAX_RECORD_BYTES / 1e6:g}); a "
                        "larger one is refused before it is read")


def _add_record_args(p):
    """The records and the flags of their posterior: of ``fit``, ``sample`` and ``diagnose``."""
    p.add_argument("data", nargs="+", metavar="DATA.csv", help="records of one rig, each once")
    _add_max_record_arg(p)
    _add_forcing_args(p, records=True)
    p.add_argument("--start", metavar="FILE.json",
                   help="rough start and centre of the default priors: the JSON of simulate "
                        "--params or of bayespend start; searched from where it does not follow "
                        "the records (default: estimated from the records)")
    p.add_argument("--noise", choices=["shared", "per_channel", "known"], default="shared",
                   help="angle noise sd: one sampled sd, one per channel, or --noise-deg")
    _number_option(p, "--noise-deg", type=float,
                   help="known noise sd, degrees (with --noise known)")
    p.add_argument("--ar1", action="store_true", help="correlated (AR(1)) noise")
    p.add_argument("--fix", metavar="NAME=VALUE,...", help="parameters held fixed")
    p.add_argument("--prior", action="append", metavar="NAME=LOW:HIGH",
                   help="replace a default prior (log-uniform for positive parameters, "
                        "uniform otherwise); repeatable")
    p.add_argument("--initial-state", choices=["auto", "rest", "record", "estimate"],
                   default="auto", help="auto (default): rest for driven records, estimated "
                                        "about the state read off the record for free swings; "
                                        "or rest, record (read off it), estimate for all")
    p.add_argument("--window", default="auto", metavar="SECONDS|auto|none",
                   help="multiple-shooting windows for long or chaotic records; auto "
                        "(default): for a free swing over 5 s, from how long a first fit "
                        "predicts it; for a driven record, windows of the start search's "
                        "length where it follows them but not the whole record, else "
                        "one trajectory")
    _add_extension_args(p)
    p.add_argument("--out", required=True, metavar="DIR",
                   help="the run folder: created, or an earlier run of the same command "
                        "replaced (see --force; sample continues its own with --resume)")
    p.add_argument("--force", action="store_true",
                   help="write over a folder that holds another kind of run (or, for sample, "
                        "a stored chain), or into a folder that is not a run folder, beside "
                        "its files (a file bayespend did not write is never replaced)")


def _add_scheduler_args(p, *, workers=True):
    """``--scheduler`` (and ``--workers``) of the Dask studies."""
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler of an existing cluster (default: a local cluster of one "
                        "single-threaded process per core)")
    if workers:
        p.add_argument("--workers", type=positive_int,
                       help="processes of the local cluster (default: every core)")


# --------------------------------------------------------------------------
# The sub-commands
# --------------------------------------------------------------------------


def _add_simulate_command(sub):
    """``bayespend simulate``: a record simulated from the parameters."""
    p = sub.add_parser("simulate", help="simulate a pendulum and write a record (CSV)",
                       description="Simulate the pendulum from rest (or --y0) and write a "
                                   "record; the reference experiment by default.")
    p.add_argument("--links", type=int, default=3, help="number of links (default: 3)")
    p.add_argument("--params", metavar="FILE.json",
                   help="JSON object name -> value (or one under key 'mu'); names: "
                        + ", ".join(param_names(3)) + " (default: the reference values)")
    _add_forcing_args(p)
    _number_option(p, "--t-end", type=float, default=100.0, help="duration, s (default: 100)")
    _number_option(p, "--dt", type=float, default=0.01,
                   help="sample interval, s (default: 0.01)")
    _number_option(p, "--y0", metavar="a1,...,aN,w1,...,wN",
                   help="initial angles (rad) then rates (rad/s); rest by default")
    _number_option(p, "--noise-deg", type=float, default=0.0,
                   help="sd of white angle noise, degrees (default: 0)")
    p.add_argument("--seed", type=seed_value, default=None, help="seed of the noise")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="the record to write")
    p.add_argument("--plot", metavar="FILE.png", help="also plot the angles")
    p.set_defaults(run=cmd_simulate)


def _add_convert_command(sub):
    """``bayespend convert``: a record from marker tracks."""
    p = sub.add_parser("convert", help="a record from another format (marker tracks)",
                       description="Turn pivot/joint/tip image coordinates of a tracked "
                                   "pendulum into a record of absolute link angles from the "
                                   "downward vertical, unwrapped.")
    p.add_argument("--markers", required=True, metavar="TRACK.csv",
                   help="columns t (s) or frame, then x0,y0 (pivot), x1,y1, ..., xN,yN")
    p.add_argument("--y-axis", choices=["down", "up"], default="down",
                   help="direction of the image's +y axis (default: down, as image rows)")
    _number_option(p, "--fps", type=positive_float, help="frame rate, with a frame column")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="the record to write")
    p.set_defaults(run=cmd_convert)


def _add_start_command(sub):
    """``bayespend start``: a start for mu from the records alone."""
    p = sub.add_parser("start", help="a start for mu from the data alone (equation error)",
                       description="Estimate mu from the records by equation-error regression "
                                   "(docs/design.md §3.3); writes FILE.json for --start.")
    p.add_argument("data", nargs="+", metavar="DATA.csv", help="records of one rig, each once")
    _add_max_record_arg(p)
    _add_forcing_args(p, records=True)
    p.add_argument("--out", required=True, metavar="FILE.json",
                   help="the start to write, for --start of fit, sample and diagnose")
    p.set_defaults(run=cmd_start)


def _add_fit_command(sub):
    """``bayespend fit``: the optimum of F and its Laplace approximation."""
    p = sub.add_parser("fit", help="least-squares optimum of F and its Laplace approximation",
                       description="Minimise F(mu), the sum of squared angle deviations, from a "
                                   "rough start; writes DIR/fit.json.")
    _add_record_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(run=cmd_fit)


def _add_sample_command(sub):
    """``bayespend sample``: the posterior by emcee, started at the optimum."""
    p = sub.add_parser("sample", help="posterior by emcee, started at the optimum",
                       description="Fit, then sample the posterior with emcee; writes "
                                   "DIR/chain.h5 (every finished step: interrupt at any time "
                                   "and continue with --resume), DIR/posterior.nc and "
                                   "DIR/summary.json.")
    _add_record_args(p)
    p.add_argument("--walkers", type=positive_int,
                   help="walkers, at least twice the parameters (default: 4 per parameter)")
    p.add_argument("--steps", type=positive_int,
                   help="steps of the chain in all: a --resume runs the steps it lacks "
                        "(default: until every parameter reaches --ess)")
    p.add_argument("--ess", type=positive_float, default=1000.0,
                   help="effective sample size to stop at, checked with ArviZ's ess_bulk "
                        "(default 1000)")
    p.add_argument("--max-steps", type=positive_int, default=20000,
                   help="cap without --steps")
    p.add_argument("--seed", type=seed_value, help="seed of the walkers and the sampler")
    p.add_argument("--resume", action="store_true",
                   help="continue DIR/chain.h5 (refused if the flags or records differ)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="map the walkers over this Dask scheduler's cluster (long records, "
                        "where one evaluation is expensive)")
    p.add_argument("--model", metavar="RUN_DIR",
                   help="sample the model of this run folder (its model.json: extensions held "
                        "and free, noise model, fixed values; started at its optimum) on "
                        "DATA.csv; not with --free, --extensions, --fix, --start, --noise-deg "
                        "or --ar1")
    p.set_defaults(run=cmd_sample)


def _add_report_command(sub):
    """``bayespend report``: the identifiability report of a sample run."""
    p = sub.add_parser("report", help="identifiability, diagnostic plots and a summary page",
                       description="Read a finished sample run from DIR and write "
                                   "DIR/identifiability.json, the plots and DIR/report.md.")
    p.add_argument("dir", metavar="DIR", help="the --out folder of bayespend sample")
    _add_max_record_arg(p)
    _add_extension_args(p, confirm=True)
    p.set_defaults(run=cmd_report)


def _add_folder_args(p, *, what):
    """``--out DIR`` and ``--force`` of a command over a run folder's model."""
    p.add_argument("--out", required=True, metavar="DIR",
                   help=f"the folder of the {what}: created, or an earlier one replaced")
    p.add_argument("--force", action="store_true",
                   help="write over a folder of another kind of run, or beside files "
                        "bayespend did not write (never replaced)")


def _add_prediction_args(p, *, what):
    """The flags ``predict`` and ``compare`` share: each record's start, the band, the folder."""
    p.add_argument("--initial-state", choices=["estimate", "record"], default="estimate",
                   help="each record's start: estimate (default), fitted "
                        "with every model parameter held; record, read off the record (its "
                        "omega columns where present, else the smoothed record: its error at "
                        "the record's edge stays in one trajectory)")
    _number_option(p, "--window", type=positive_float, metavar="SECONDS",
                   help="predict stretches of SECONDS, each from the state read off the record "
                        "at its start, as the fit's windows are (a chaotic record); default: one "
                        "trajectory")
    p.add_argument("--seed", type=seed_value, default=0, help="of the noise of the band")
    _add_max_record_arg(p)
    _add_folder_args(p, what=what)


def _add_predict_command(sub):
    """``bayespend predict``: the model of a run folder on records it was not fitted on."""
    p = sub.add_parser("predict", help="predict new records with the model of a run folder",
                       description="Simulate each RECORD with the model of RUN_DIR (its "
                                   "model.json: a fit's optimum, a sample run's posterior, a "
                                   "diagnosis's final model) from the record's own start, and "
                                   "write DIR/prediction.json, a figure per record and "
                                   "DIR/report.html.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="the --out folder of fit, sample or diagnose")
    p.add_argument("records", nargs="+", metavar="RECORD.csv",
                   help="records of the same rig, driven as their tau columns or '# forcing:' "
                        "line say")
    _add_prediction_args(p, what="prediction")
    p.set_defaults(run=cmd_predict)


def _add_compare_command(sub):
    """``bayespend compare``: the models of several run folders side by side."""
    p = sub.add_parser("compare", help="compare the models of run folders on the same records",
                       description="Predict the same records with the model of each RUN_DIR and "
                                   "write, side by side, the held-out rms per record and "
                                   "channel, the BIC, PSIS-LOO (models with posterior draws) "
                                   "and the shared parameters: DIR/comparison.json, "
                                   "DIR/comparison.png, DIR/report.html.")
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                   help="two or more --out folders of fit, sample or diagnose")
    p.add_argument("--records", nargs="+", metavar="RECORD.csv",
                   help="the records (default: those the models were fitted on)")
    _add_prediction_args(p, what="comparison")
    p.set_defaults(run=cmd_compare)


def _add_design_command(sub):
    """``bayespend design``: which run to make next, ranked by the expected posterior sd."""
    p = sub.add_parser("design", help="rank candidate next experiments by the sd they leave",
                       description="For each candidate next experiment (a drive over --space, "
                                   "or free swings from --start), the expected posterior sd "
                                   "of each target after a joint fit of RUN_DIR's records with "
                                   "the new one: the current precision plus the candidate's "
                                   "Fisher information along its simulated trajectory. Writes "
                                   "DIR/design.json, DIR/design.png and DIR/report.html.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="the --out folder of fit, sample or diagnose")
    p.add_argument("--target", metavar="P,...",
                   help="the parameters to pin down (default: those whose relative sd is "
                        "above 0.1, else the three least determined)")
    p.add_argument("--discriminate", metavar="A,B",
                   help="rank by the expected delta BIC between two hypotheses the run could "
                        "not tell apart, each 'none' or extension coefficients joined by '+', "
                        "e.g. 'coulomb_friction[2],quadratic_drag[2]' (refits the run's "
                        "records; writes DIR/discrimination.json)")
    p.add_argument("--forcing", metavar="TYPE",
                   help="the drive of the candidates: square, sine, a registered forcing, or "
                        "none (free swings) (default: the run's own)")
    p.add_argument("--space", metavar="NAME=LOW:HIGH[:K],...",
                   help="the candidate grid over the drive's entries, e.g. "
                        "freq=0.2:1.2,q=0.5:3,phase=0 (K points per range; default: 10 per "
                        "range up to two ranges; default space: the run's frequency and "
                        "amplitude from 0.5x to 2x)")
    _number_option(p, "--start", metavar="a1,...,aN[,w1,...,wN][;...]",
                   help="start states of the candidates (rad, rad/s; rates zero when left "
                        "out), ';' between several (default: rest for a drive; for free "
                        "swings, the run's own release scaled 0.25x-2x and each link alone)")
    _number_option(p, "--duration", type=positive_float, metavar="S",
                   help="length of the new record, s (default: the run's first record's)")
    _number_option(p, "--rate", type=positive_float, metavar="HZ",
                   help="sampling rate of the new record (default: the run's first record's)")
    _number_option(p, "--noise-deg", type=positive_float,
                   help="planned noise sd, degrees (default: the run's own estimate)")
    p.add_argument("--seed", type=seed_value, default=0,
                   help="of the planned records' noise (the ranking does not depend on the "
                        "number of workers)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="score the candidates on this Dask cluster (default: in this process, "
                        "or a local cluster with --workers)")
    p.add_argument("--workers", type=positive_int,
                   help="score the candidates on a local Dask cluster of this many processes")
    _add_max_record_arg(p)
    _add_folder_args(p, what="design")
    p.set_defaults(run=cmd_design)


def _add_diagnose_command(sub):
    """``bayespend diagnose``: what the model gets wrong, its cause, and the gain."""
    p = sub.add_parser("diagnose", help="what the model gets wrong, its cause, and the gain",
                       description="Fit, test the residuals against the records' noise floor, "
                                   "rank the model extensions by a score test, refit the best, "
                                   "and name a cause only when decisive; writes "
                                   "DIR/diagnosis.json, DIR/diagnosis.md and plots.")
    _add_record_args(p)
    p.add_argument("--candidates", metavar="NAME,...",
                   help="extensions (all placements, e.g. coulomb_friction) or coefficients "
                        "(coulomb_friction[2]) to try (default: every one)")
    p.add_argument("--confirm", type=positive_int, default=3, metavar="N",
                   help="best-scoring candidates to refit (default: 3)")
    p.add_argument("--outside-library", action="store_true",
                   help="search for the missing torque outside the library of effects where "
                        "the path ends above the noise floor, also with --candidates (without "
                        "--candidates it does so by default)")
    p.add_argument("--max-time", type=float, metavar="SECONDS",
                   help="stop after this many seconds from the command's start (a fit under "
                        "way stops at its next batch of simulations): the diagnosis found so far "
                        "is written (partial) and --resume goes on from it (exit code 7)")
    p.add_argument("--resume", action="store_true",
                   help="go on with the stopped or interrupted diagnosis in --out, taking every "
                        "fit that finished from DIR/fits (the same flags as that run)")
    p.add_argument("--seed", type=seed_value, help="seed of the Laplace draws for the ELPD")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(run=cmd_diagnose)


def _add_demo_command(sub):
    """``bayespend demo``: the whole workflow on the shipped records."""
    p = sub.add_parser("demo", help="the whole workflow on the shipped records",
                       description="Fit, sample, identifiability report, diagnosis and the "
                                   "extended model on the shipped stand-in for the reference "
                                   "experiment; writes DIR/summary.md and everything it links.")
    p.add_argument("--out", default="bayespend-demo", metavar="DIR",
                   help="output folder (default: bayespend-demo)")
    p.add_argument("--quick", action="store_true",
                   help="every stage on 20 s of each record, with short chains (about a minute)")
    p.add_argument("--seed", type=seed_value, default=0, help="seed of the start and the sampler")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.add_argument("--force", action="store_true",
                   help="write over a folder that holds another kind of run, or into one that "
                        "is not a run folder, beside its files (never over them)")
    p.set_defaults(run=cmd_demo)


def _add_data_command(sub):
    """``bayespend data path``: the paths of the shipped records."""
    p = sub.add_parser("data", help="where the shipped records are",
                       description="bayespend data path [FILE ...]: the full path of each shipped "
                                   "record named (e.g. reference/reference_0.6Hz.csv), or the "
                                   "names of them all; for commands run outside the repository, "
                                   "e.g. bayespend fit \"$(bayespend data path "
                                   "reference/reference_0.6Hz.csv)\".")
    p.add_argument("action", choices=["path"], help="path: print where the files are")
    p.add_argument("files", nargs="*", metavar="FILE",
                   help="shipped records, relative to the data folder (none: list them all)")
    p.set_defaults(run=cmd_data)


def _add_inspect_command(sub):
    """``bayespend inspect``: validate a record and describe it."""
    p = sub.add_parser("inspect", help="validate a record and describe it")
    p.add_argument("data", metavar="DATA.csv", help="the record (CSV) to check")
    _add_max_record_arg(p)
    p.set_defaults(run=cmd_inspect)


def _add_sweep_command(sub):
    """``bayespend sweep``: the bifurcation sweep over the drive frequency."""
    p = sub.add_parser("sweep", help="bifurcation sweep: periodic or chaotic vs drive frequency",
                       description="Poincare section and largest Lyapunov exponent at K drive "
                                   "frequencies from A to B (square drive in joint 1, from "
                                   "rest); writes DIR/sweep.json and DIR/bifurcation.png.")
    _number_option(p, "--freq-min", type=float, required=True, metavar="A",
                   help="lowest frequency, Hz")
    _number_option(p, "--freq-max", type=float, required=True, metavar="B",
                   help="highest frequency, Hz")
    p.add_argument("--n", type=int, required=True, metavar="K", help="number of frequencies")
    _number_option(p, "--t-transient", type=float, default=200.0,
                   help="time the section and the exponent start, s (default: 200)")
    p.add_argument("--periods", type=int, default=100,
                   help="drive periods after the transient (default: 100)")
    _number_option(p, "--q", type=float, default=2.0,
                   help="drive amplitude, N m (default: 2)")
    _number_option(p, "--phase", type=float, default=0.163,
                   help="initial phase, rad (default: 0.163)")
    p.add_argument("--params", metavar="FILE.json",
                   help="parameters as for simulate --params (default: the reference values)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="DIR", help="the folder of the results (created)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the frequencies on this Dask scheduler's cluster")
    p.set_defaults(run=cmd_sweep)


def _add_calibrate_command(sub):
    """``bayespend calibrate``: its studies ``posterior`` and ``diagnosis``."""
    p = sub.add_parser("calibrate", help="calibration at scale: SBC and the diagnosis's power",
                       description="Thousands of seeded fits on Dask distributed; every "
                                   "finished task is kept in DIR/tasks, so a rerun skips it.")
    calibrate = p.add_subparsers(dest="study", required=True, metavar="STUDY")
    _add_calibrate_posterior_study(calibrate)
    _add_calibrate_diagnosis_study(calibrate)


def _add_calibrate_posterior_study(calibrate):
    """``bayespend calibrate posterior``: simulation-based calibration."""
    p = calibrate.add_parser("posterior", help="simulation-based calibration (Talts et al. 2018)",
                             description="Draw datasets from the prior, fit and sample each, "
                                         "rank the truths among the draws; writes "
                                         "DIR/sbc.json and DIR/sbc_ranks.png.")
    p.add_argument("--datasets", type=positive_int, default=100, help="(default: 100)")
    p.add_argument("--prior", choices=["narrow", "default"], default="narrow",
                   help="log-normal around the reference values (narrow, default) or the "
                        "package's default priors")
    p.add_argument("--prior-width", type=positive_float, default=0.05,
                   help="sd of log mu of the narrow prior (default: 0.05)")
    _number_option(p, "--noise-deg", type=float, default=0.1,
                   help="median noise sd of the narrow prior, degrees (default: 0.1)")
    p.add_argument("--duration", type=positive_float, default=10.0,
                   help="record length, s (default: 10)")
    p.add_argument("--dt", type=positive_float, default=0.01, help="sample interval, s")
    p.add_argument("--ess", type=positive_float, default=200.0,
                   help="target ESS of each chain (default: 200)")
    p.add_argument("--max-steps", type=positive_int, default=3000,
                   help="step cap of each chain (default: 3000)")
    p.add_argument("--draws", type=positive_int, default=99,
                   help="thinned draws each truth is ranked among (default: 99)")
    p.add_argument("--bins", type=positive_int, help="histogram bins (default: datasets / 10)")
    p.add_argument("--seed", type=seed_value, default=0, help="base seed (default: 0)")
    _add_scheduler_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="DIR", help="the folder of the results (created)")
    p.set_defaults(run=cmd_calibrate_posterior)


def _add_calibrate_diagnosis_study(calibrate):
    """``bayespend calibrate diagnosis``: the power of the diagnosis, its false alarms."""
    p = calibrate.add_parser("diagnosis", help="power of the diagnosis, false alarms",
                             description="Hide each effect at each placement and magnitude in "
                                         "records of the reference rig, diagnose them, and "
                                         "diagnose clean records; writes DIR/power.json and a "
                                         "power-curve figure per length and noise.")
    p.add_argument("--effects", metavar="NAME,...", help="effects to hide (default: every one)")
    p.add_argument("--placements", metavar="NAME[j],...",
                   help="coefficients to hide (default: every placement of --effects)")
    p.add_argument("--magnitudes", action="append", metavar="NAME=LOW:HIGH:COUNT",
                   help="magnitude grid of an effect or coefficient (geometric), or "
                        "NAME=V1,V2,...; repeatable")
    p.add_argument("--durations", default="20", metavar="S,...",
                   help="record lengths, s (default: 20)")
    p.add_argument("--noise-deg", default="0.1", metavar="DEG,...",
                   help="noise sds, degrees (default: 0.1)")
    p.add_argument("--datasets", type=positive_int, default=20,
                   help="records per magnitude (default: 20)")
    p.add_argument("--clean", type=int, default=100,
                   help="clean records per length and noise (default: 100)")
    p.add_argument("--seed", type=seed_value, default=0, help="base seed (default: 0)")
    _add_scheduler_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="DIR", help="the folder of the results (created)")
    p.set_defaults(run=cmd_calibrate_diagnosis)


def build_parser() -> argparse.ArgumentParser:
    """The parser of the ``bayespend`` command, one ``_add_NAME_command`` per sub-command."""
    parser = _Parser(
        prog="bayespend",
        description="Bayesian parameter estimation of driven multi-link physical pendulums.",
        epilog="exit codes:\n" + "\n".join(f"  {code:<5d}{words}"
                                            for code, words in EXIT_CODES.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"bayespend {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_simulate_command(sub)
    _add_convert_command(sub)
    _add_start_command(sub)
    _add_fit_command(sub)
    _add_sample_command(sub)
    _add_report_command(sub)
    _add_diagnose_command(sub)
    _add_predict_command(sub)
    _add_compare_command(sub)
    _add_design_command(sub)
    _add_demo_command(sub)
    _add_inspect_command(sub)
    _add_data_command(sub)
    _add_sweep_command(sub)
    _add_calibrate_command(sub)
    return parser


# --------------------------------------------------------------------------
# The entry point
# --------------------------------------------------------------------------


@contextmanager
def _one_line_warnings():
    """Show each warning as one line ``warning: ...``, without the source line."""
    def show(message, category, filename, lineno, file=None, line=None):
        text = escape_control(" ".join(str(message).split()))
        print(f"warning: {text}", file=sys.stderr if file is None else file)

    saved = warnings.showwarning
    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = saved


#: Commands that write a run folder (``--out DIR``): one process at a time.
_FOLDER_COMMANDS = ("fit", "sample", "diagnose", "predict", "compare", "design")


def _held_folder(args):
    """The lock on the run folder of a command that writes one (else a no-op)."""
    return RunFolder(args.out).lock() if args.command in _FOLDER_COMMANDS else nullcontext()


def _interrupt_hint(args):
    """What an interrupted command keeps, and how to go on.

    (An interrupt of sample's chain itself is said where it is caught, with its steps.)
    """
    if args.command == "sample":
        if RunFolder(args.out).chain_file.exists():
            return "the chain keeps every finished step: run the same command with --resume"
        return "no step of the chain was run: run the command again"
    if args.command == "diagnose" and (Path(args.out) / "fits").is_dir():
        return ("its finished fits are kept: run the same command with --resume to go on "
                "from them")
    if args.command == "calibrate":
        return "its finished tasks are kept in --out: the same command continues from them"
    return "nothing of it is kept to resume: run the command again"


def main(argv=None) -> int:
    """Entry point of the ``bayespend`` command."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(_join_negative_values(argv))
    args.command_line = ["bayespend", *argv]
    with _one_line_warnings():
        try:
            with _held_folder(args):
                return args.run(args)
        except (CLIError, RecordError, OSError, ValueError) as exc:
            message = escape_control(" ".join(error_words(exc).split()))
            print(f"bayespend {args.command}: error: {message}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"bayespend {args.command}: interrupted; {_interrupt_hint(args)}",
                  file=sys.stderr)
            return 130


if __name__ == "__main__":
    sys.exit(main())
