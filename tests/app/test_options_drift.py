"""One definition of each option (solver/option_table.py); the forms that cannot be
derived from it at run time (type-checker Literals) are checked against it here."""

import dataclasses
import typing

import pytest
from pydantic import ValidationError

from app.scenarios.format import AvoidanceSpec
from app.schemas import Fallback, JobState, Method, OptionsIn, SwarmOptionsIn, to_options
from app.service.jobs import STATES
from app.service.settings import Settings
from solver.option_table import FALLBACKS, METHODS, OPTION, OPTIONS
from solver.types import Options, Status


def test_every_solver_option_is_in_the_table_with_its_default():
    fields = {f.name: f.default for f in dataclasses.fields(Options)}
    assert set(fields) == set(OPTION), "add the option to solver/option_table.py"
    for name, value in fields.items():
        assert value == OPTION[name].default, name


def test_request_and_scenario_schemas_have_the_table_defaults():
    swarm = {o.name for o in OPTIONS if o.swarm}
    for model in (OptionsIn, SwarmOptionsIn, AvoidanceSpec):
        names = set(model.model_fields)
        assert names == set(OPTION) - (swarm if model is OptionsIn else set()), model
        for name in names:
            d = model.model_fields[name].default
            want = OPTION[name].default
            assert (tuple(d) if isinstance(d, list) else d) == want, (model, name)
    # Validated defaults convert to the solver's defaults exactly.
    assert to_options(SwarmOptionsIn()) == Options()


@pytest.mark.parametrize("spec", [o for o in OPTIONS if o.kind in ("float", "int")],
                         ids=lambda o: o.name)  # fmt: skip
def test_bounds_agree_between_request_and_solver(spec):
    """Just outside a bound: refused by both; at the bound: accepted by both."""
    for value, ok in ((spec.lo, not spec.lo_open), (spec.hi, True)):
        if value is None:
            continue
        value = int(value) if spec.kind == "int" else float(value)
        try:
            SwarmOptionsIn.model_validate({spec.name: value})
            schema_ok = True
        except ValidationError:
            schema_ok = False
        try:
            Options(**{spec.name: value})
            solver_ok = True
        except ValueError:
            solver_ok = False
        assert schema_ok == ok == solver_ok, (spec.name, value)
    if spec.hi is not None:
        over = spec.hi + (1 if spec.kind == "int" else spec.hi * 1e-6 + 1e-9)
        with pytest.raises(ValidationError, match=spec.name):
            SwarmOptionsIn.model_validate({spec.name: over})
        with pytest.raises(ValueError, match=spec.name):
            Options(**{spec.name: over})


def test_spelled_twice_for_the_type_checker_agree():
    assert typing.get_args(Method) == METHODS
    assert typing.get_args(Fallback) == FALLBACKS
    assert typing.get_args(JobState) == STATES
    assert Settings.model_fields["default_method"].default == OPTION["method"].default
    with pytest.raises(ValidationError, match="default_method"):
        Settings(default_method="magic")
    assert [s.value for s in Status] == ["optimal", "grid", "relaxed", "stop"]


def test_request_options_are_cached_by_value_not_by_request():
    a = OptionsIn.model_validate_json(b'{"time_horizon": 4.0, "fallback": ["relaxed"]}')
    b = OptionsIn.model_validate_json(b'{"time_horizon": 4.0, "fallback": ["relaxed"]}')
    assert to_options(a) is to_options(b)  # one Options for equal values
    c = OptionsIn.model_validate_json(b'{"time_horizon": 4.5, "fallback": ["relaxed"]}')
    d = OptionsIn.model_validate_json(b'{"time_horizon": 4.0, "fallback": ["relaxed", "brake"]}')
    assert to_options(c).time_horizon == 4.5 and to_options(c).fallback == ("relaxed",)
    assert to_options(d).time_horizon == 4.0 and to_options(d).fallback == ("relaxed", "brake")
    # A field set after validation (as the service sets its default method) counts too.
    a.method = "vo"
    assert to_options(a).method == "vo" and to_options(b).method == "orca"
    # Swarm options keep their neighbour search; request options have none to keep.
    s = SwarmOptionsIn.model_validate_json(b'{"time_horizon": 4.0, "fallback": ["relaxed"]}')
    assert to_options(s) == to_options(b)
    wide = SwarmOptionsIn.model_validate_json(b'{"neighbor_distance": 30.0}')
    assert to_options(wide).neighbor_distance == 30.0
