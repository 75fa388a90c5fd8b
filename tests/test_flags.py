"""No flag is accepted and then ignored (issue 26 item 6): every flag that defines the posterior changes it.

The flags are enumerated from ``bayespend fit``'s own parser, so a flag
added later without a case here fails the test until it has one.  Each case
gives the flag a value other than its default and builds the posterior as
the command does (``settings_from_args``, then ``posterior_from_settings``),
with ``--start`` at the reference values; the description of the posterior
(what ``run.json`` records) must change where the flag says it does.
"""

import json

import numpy as np
import pytest

import bayespend as bp
from bayespend.app.cli import build_parser
from bayespend.app.cli_flags import settings_from_args
from bayespend.app.identity import posterior_description
from bayespend.app.posterior_settings import posterior_from_settings

#: Flags that do not define the posterior: where the run goes, how it talks,
#: what may be read.
NOT_THE_POSTERIOR = {"-h", "--help", "--out", "--force", "--quiet", "--max-record-mb"}

#: Flag -> (its other value(s), the keys of the posterior's description it changes).
CASES = {
    "--forcing": (["--forcing", "sine"], {"experiments"}),
    "--q": (["--q", "1.5"], {"experiments"}),
    "--freq": (["--freq", "0.5"], {"experiments"}),
    "--phase": (["--phase", "0.3"], {"experiments"}),
    "--start": (["--start", "{other_start}"], {"priors"}),
    "--noise": (["--noise", "per_channel"], {"names", "noise", "priors"}),
    "--noise-deg": (["--noise", "known", "--noise-deg", "0.1"], {"names", "noise", "known_sd",
                                                                 "priors"}),
    "--ar1": (["--ar1"], {"names", "ar1", "priors"}),
    "--fix": (["--fix", "c1=0.1"], {"names", "fixed"}),
    "--prior": (["--prior", "c1=0.05:0.5"], {"priors"}),
    "--initial-state": (["--initial-state", "estimate"], {"names", "priors", "experiments"}),
    "--window": (["--window", "1"], {"experiments"}),
    "--free": (["--free", "coulomb_friction[2]"], {"names", "free_extensions", "priors"}),
    "--extensions": (["--extensions", "coulomb_friction[2]=0.01"], {"extensions"}),
}


def fit_options():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.choices and "fit" in a.choices)  # no public list
    return sorted(option for action in sub.choices["fit"]._actions
                  for option in action.option_strings if option.startswith("--") or option == "-h")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A driven record whose file says nothing of its drive (so every drive flag is taken), and two starts."""
    folder = tmp_path_factory.mktemp("flags")
    drive = bp.SquareWave(2.0, 0.4, 0.163)
    record = bp.synthetic_record(bp.PAPER_PARAMS, drive, np.arange(0, 5, 0.01),
                                 noise_sd=np.deg2rad(0.1), seed=1)
    path = folder / "record.csv"
    bp.write_record(path, record)
    text = [line for line in path.read_text().splitlines() if not line.startswith("# forcing")]
    path.write_text("\n".join(text) + "\n")
    start, other = folder / "start.json", folder / "other.json"
    start.write_text(json.dumps({"mu": bp.params_to_dict(bp.PAPER_PARAMS)}))
    other.write_text(json.dumps({"mu": bp.params_to_dict(bp.PAPER_PARAMS * 1.5)}))
    return path, start, other


def description(files, extra):
    path, start, other = files
    base = ["fit", str(path), "--out", "unused", "--forcing", "square", "--start", str(start)]
    extra = [str(other) if word == "{other_start}" else word for word in extra]
    args = build_parser().parse_args(base + extra)
    return posterior_description(posterior_from_settings(settings_from_args(args)))


def test_every_flag_that_defines_the_posterior_has_a_case():
    assert sorted(set(fit_options()) - NOT_THE_POSTERIOR) == sorted(CASES)


@pytest.mark.parametrize("flag", sorted(CASES))
def test_a_flag_given_changes_the_posterior_where_it_says(files, flag):
    default = description(files, [])
    extra, keys = CASES[flag]
    changed = description(files, extra)
    differ = {key for key in default if changed[key] != default[key]}
    # The priors may change too: a --start that no longer follows the record
    # under the model the flag makes is searched from (check_given_start).
    assert keys <= differ <= keys | {"priors"}
