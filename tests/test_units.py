"""The unit of every parameter, and of each relative to the entry of mu that fixes a free swing's scale."""

import pytest

from bayespend.inference.units import parameter_unit, relative_unit, shown_in


@pytest.mark.parametrize("unit, reference, expected", [
    ("kg m²", "B1", "B1"), ("kg m²/s²", "B1", "B1/s²"), ("kg m²/s", "B1", "B1/s"),
    ("N m", "B1", "B1/s²"), ("N m / rad", "B1", "B1/s² per rad"),
    # Another entry as the scale: M1 is kg m²/s², so an inertia is M1 s².
    ("kg m²", "M1", "M1 s²"), ("N m", "M1", "M1"), ("kg m²/s", "M1", "M1 s"),
    # Units that do not scale with mu stay.
    ("rad", "B1", "rad"), ("s", "B1", "s"), ("", "B1", ""), ("rad/s", "B1", "rad/s"),
])
def test_relative_units_follow_the_dimensions_of_mu(unit, reference, expected):
    assert relative_unit(unit, reference) == expected


def test_every_kind_of_parameter_has_its_unit():
    assert [parameter_unit(n) for n in ("B1", "N23", "M3", "c2")] == [
        "kg m²", "kg m²", "kg m²/s²", "kg m²/s"]
    assert parameter_unit("sigma2") == "rad" and parameter_unit("ar1") == ""
    assert parameter_unit("w3:psi1@1.5") == "rad" and parameter_unit("w3:omega2@1.5") == "rad/s"
    assert parameter_unit("coulomb_friction[2]") == "N m"
    assert parameter_unit("coulomb_friction[2]", scale_reference="B1") == "B1/s²"
    assert parameter_unit("sensor_offset[1]", scale_reference="B1") == "rad"
    assert parameter_unit("forcing_lag", scale_reference="B1") == "s"
    assert parameter_unit("no_such_effect[1]") == ""


def test_angles_are_shown_in_degrees():
    assert shown_in("rad")[1] == "deg" and shown_in("rad/s")[1] == "deg/s"
    assert shown_in("rad")[0] == pytest.approx(57.29577951308232)
    assert shown_in("kg m²") == (1.0, "kg m²") and shown_in("N m") == (1.0, "N m")
    assert parameter_unit("quadratic_drag[2]", scale_reference="B1") == "B1"
