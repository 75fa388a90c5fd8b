"""The flags of the ``bayespend`` command: argparse types and the parsing of their values.

Each function turns the text of a flag (or of a file a flag names) into the
value the library takes, checked, and says what is wrong in the flag's own
words (:class:`~bayespend.app.exit_codes.CLIError`).  Its own module: the
parser (:mod:`bayespend.app.cli`) takes the argparse types from here, and the
commands (:mod:`bayespend.app.commands`) the values, so that neither holds
the other's rules.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..model.forcing import NoForcing, SineWave, SquareWave
from ..model.parameters import PAPER_PARAMS, check_fixed_realisable, params_from_dict
from .exit_codes import CLIError
from .posterior_settings import PosteriorSettings

__all__ = ["DRIVE_DEFAULTS", "check_fix_realisable", "default_params", "drive_options",
           "forcing_from_args", "max_record_bytes", "parse_fix", "parse_floats", "parse_free",
           "parse_magnitudes", "parse_priors", "parse_values", "positive_float", "positive_int",
           "read_json_object", "read_params", "seed_value", "settings_from_args",
           "writable_parent"]


# --------------------------------------------------------------------------
# argparse types
# --------------------------------------------------------------------------


def _positive(convert, what):
    """argparse type of a positive finite number: checked when the flags are parsed."""
    def parse(text):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a positive {what}, got {text!r}") from None
        if not (np.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be a positive {what}, got {text}")
        return value
    return parse


#: argparse type of a positive integer.
positive_int = _positive(int, "integer")
#: argparse type of a positive finite number.
positive_float = _positive(float, "number")


def seed_value(text):
    """argparse type of a seed: NumPy takes non-negative integers only."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value


# --------------------------------------------------------------------------
# Parameters and the drive
# --------------------------------------------------------------------------


def read_json_object(path, what):
    """A JSON object from ``path``, or the one under its key ``mu``."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise CLIError(f"cannot read {what} {path}: {exc.strerror}") from None
    try:
        values = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CLIError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if isinstance(values, dict) and isinstance(values.get("mu"), dict):
        values = values["mu"]
    if not isinstance(values, dict):
        raise CLIError(f"{path}: expected a JSON object of parameter name -> value "
                       "(or one under the key 'mu')")
    return values


def read_params(path, n_links):
    """``mu`` from a JSON object name -> value, or such an object under key ``mu``."""
    values = read_json_object(path, "parameter file")
    default = PAPER_PARAMS if n_links == 3 else None
    try:
        return params_from_dict(values, n_links, default=default)
    except ValueError as exc:
        raise CLIError(f"{path}: {exc}") from None


def default_params(args):
    """``mu`` of ``--params``, or the reference values of the triple pendulum."""
    if args.params:
        return read_params(args.params, args.links)
    if args.links != 3:
        raise CLIError(f"--params is required for --links {args.links}: reference values exist "
                       "for the triple pendulum only")
    return np.array(PAPER_PARAMS)


#: The drive of ``simulate`` and, with ``--forcing square`` or ``sine``, of the
#: record commands when a number is not given: the reference experiment's.
DRIVE_DEFAULTS = {"q": 2.0, "freq": "0.4", "phase": 0.163}


def drive_options(args):
    """``forcing, q, freq, phase`` of the settings.

    Without ``--forcing``, each record's own forcing, or the square drive when
    a drive number (``--q``, ``--freq``, ``--phase``) is given.
    """
    numbers = {name: getattr(args, name) for name in DRIVE_DEFAULTS}
    given = [f"--{name}" for name, value in numbers.items() if value is not None]
    forcing = args.forcing or ("square" if given else "record")
    if given and forcing not in ("square", "sine"):
        raise CLIError(f"{', '.join(given)} set a square or sine drive, but --forcing {forcing} "
                       + ("takes each record's own forcing" if forcing == "record"
                          else "has no such number"))
    numbers = {name: DRIVE_DEFAULTS[name] if value is None else value
               for name, value in numbers.items()}
    return dict(forcing=forcing, q=numbers["q"],
                freq=tuple(parse_floats(numbers["freq"], "--freq", None)),
                phase=numbers["phase"])


def forcing_from_args(args):
    """The forcing of ``simulate``."""
    if args.forcing == "none":
        return NoForcing()
    freq = parse_floats(args.freq, "--freq", 1)[0]
    for name, value in (("--q", args.q), ("--phase", args.phase)):
        if not np.isfinite(value):
            raise CLIError(f"{name} must be finite, got {value}")
    if freq <= 0:
        raise CLIError(f"--freq must be positive, got {args.freq}")
    return (SquareWave if args.forcing == "square" else SineWave)(args.q, freq, args.phase)


# --------------------------------------------------------------------------
# Lists of values
# --------------------------------------------------------------------------


def parse_floats(text, name, count):
    """Comma-separated numbers; ``count`` of them unless None."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise CLIError(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if (count is not None and values.size != count) or not np.all(np.isfinite(values)):
        what = f"{count} finite" if count is not None else "finite"
        raise CLIError(f"{name}: expected {what} comma-separated numbers, got {text!r}")
    return values


def parse_fix(text):
    """``--fix NAME=VALUE,...`` as a dict."""
    return parse_values(text, "--fix")


def parse_free(text):
    """``--free NAME,...`` as a tuple of names; ``--free DIR``: the free extensions of DIR's model.

    ``DIR`` is a run folder with a ``model.json`` (a diagnosis's: its named
    terms, those outside the library registered as its file describes them).
    """
    from ..inference.saved_model import MODEL_FILE, load_model

    if text and (Path(text) / MODEL_FILE).is_file():
        names = load_model(text).free_extensions
        if not names:
            raise CLIError(f"--free {text}: its model frees no extension (the diagnosis named "
                           "nothing): nothing to free")
        return tuple(names)
    return tuple(item.strip() for item in (text or "").split(",") if item.strip())


def parse_values(text, flag):
    """``NAME=VALUE,...`` as a dict."""
    values = {}
    for item in (text or "").split(","):
        if item.strip():
            name, sep, value = item.partition("=")
            if not (sep and name.strip()):
                raise CLIError(f"{flag}: expected NAME=VALUE, got {item!r}")
            try:
                values[name.strip()] = float(value)
            except ValueError:
                raise CLIError(f"{flag} {item.strip()}: {value.strip()!r} is not a number") from None
    return values


def parse_priors(items):
    """``--prior NAME=LOW:HIGH`` (repeatable) -> name -> [low, high]."""
    out = {}
    for item in items or []:
        name, eq, bounds = item.partition("=")
        low, colon, high = bounds.partition(":")
        try:
            if not (eq and colon):
                raise ValueError
            out[name.strip()] = [float(low), float(high)]
        except ValueError:
            raise ValueError(f"--prior {item!r}: expected NAME=LOW:HIGH") from None
    return out


def parse_magnitudes(items):
    """``--magnitudes NAME=LOW:HIGH:COUNT`` or ``NAME=V1,V2,...`` (repeatable) -> dict."""
    out = {}
    for item in items or []:
        name, eq, values = item.partition("=")
        try:
            if not eq:
                raise ValueError
            if ":" in values:
                low, high, count = values.split(":")
                out[name.strip()] = (float(low), float(high), int(count))
            else:
                out[name.strip()] = [float(v) for v in values.split(",")]
        except ValueError:
            raise CLIError(f"--magnitudes {item!r}: expected NAME=LOW:HIGH:COUNT or "
                           "NAME=V1,V2,...") from None
    return out


# --------------------------------------------------------------------------
# Files and the posterior
# --------------------------------------------------------------------------


def max_record_bytes(args):
    """``--max-record-mb`` in bytes, as read_record's ``max_bytes``."""
    return max(1, int(args.max_record_mb * 1e6))


def writable_parent(path, flag):
    """Create the folder of the file ``path`` now, so a bad path fails before any work."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"{flag} {path}: cannot create its folder ({exc.strerror})") from None
    if Path(path).is_dir():
        raise CLIError(f"{flag} {path} is a folder, not a file")


def check_fix_realisable(fix):
    """:func:`bayespend.model.parameters.check_fixed_realisable` of ``--fix``, as a CLI error."""
    try:
        check_fixed_realisable(fix)
    except ValueError as exc:
        raise CLIError(f"--fix {exc}") from None


def _model_options(folder, args) -> dict:
    """The settings ``--model RUN_DIR`` gives: the saved model's, as the flags would give them."""
    from ..inference.saved_model import load_model
    from ..model.parameters import param_names

    given = [flag for flag, value in (("--free", args.free), ("--extensions", args.extensions),
                                      ("--fix", args.fix), ("--start", args.start),
                                      ("--noise-deg", args.noise_deg), ("--ar1", args.ar1))
             if value]
    if given or args.noise != "shared":
        raise CLIError(f"--model {folder} gives the model: drop {', '.join(given) or '--noise'}")
    model = load_model(folder)
    held = {}
    for effect, value in model.extensions.items():
        if np.ndim(value):
            held.update({f"{effect}[{i + 1}]": float(v) for i, v in enumerate(value) if v != 0})
        else:
            held[effect] = float(value)
    return dict(free=tuple(model.free_extensions), extensions=held, fix=dict(model.fixed),
                start={name: model.values[name] for name in param_names(model.n_links)},
                noise=model.noise, ar1=model.ar1,
                noise_deg=None if model.noise_sd is None else float(np.rad2deg(
                    np.mean(model.noise_sd))))


def settings_from_args(args) -> PosteriorSettings:
    """The flags that define the posterior, checked; the records are not read yet."""
    if getattr(args, "model", None):
        options = _model_options(args.model, args)
        return PosteriorSettings(data=args.data, **drive_options(args),
                                 initial_state=args.initial_state, window=args.window,
                                 priors=parse_priors(getattr(args, "prior", None)), **options)
    check_fix_realisable(parse_fix(args.fix))
    return PosteriorSettings(
        data=args.data, **drive_options(args),
        start=read_json_object(args.start, "start file") if args.start else None,
        noise=args.noise, noise_deg=args.noise_deg, ar1=args.ar1, fix=parse_fix(args.fix),
        initial_state=args.initial_state, window=args.window,
        priors=parse_priors(getattr(args, "prior", None)),
        free=parse_free(args.free), extensions=parse_values(args.extensions, "--extensions"))
