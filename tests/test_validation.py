"""make_scene rejects bad input with an InputError naming the field."""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import numpy as np
import pytest

import cdjax
from cdjax import compaction, fit, sweep
from cdjax import config as cfgmod
from cdjax.params import Param, params_of

BOX = (10.0, 10.0)
TWO = [[2.0, 5.0, 1.0], [5.0, 5.0, 1.0]]  # two unit spheres, gap 1, resting on the floor


SOLVER_FIELDS = {f.name for f in dataclasses.fields(cdjax.SolverOptions)}


def _scene(**kw: Any) -> None:
    """make_scene of two spheres; keywords that are solver options go to ``solver``."""
    args: dict[str, Any] = {"positions": TWO, "box": BOX}
    args.update({k: v for k, v in kw.items() if k not in SOLVER_FIELDS})
    solver = cdjax.SolverOptions(**{k: v for k, v in kw.items() if k in SOLVER_FIELDS})
    cdjax.make_scene(args.pop("positions"), solver=solver, **args)


def test_input_error_is_value_error() -> None:
    assert issubclass(cdjax.InputError, ValueError)


@pytest.mark.parametrize("radius", [-1.0, 0.0, [1.0, -0.5]])
def test_bad_radius(radius: Any) -> None:
    with pytest.raises(cdjax.InputError, match=r"radius"):
        _scene(radius=radius)


@pytest.mark.parametrize("field", ["mu", "mu_t", "mu_n", "f_coh", "d_coh"])
def test_negative_law_parameter(field: str) -> None:
    law = cdjax.ContactLaw(**{field: -0.1})
    with pytest.raises(cdjax.InputError, match=rf"law\.{field}\b"):
        _scene(law=law)


@pytest.mark.parametrize("field", ["mu", "f_coh"])
def test_non_finite_law_parameter(field: str) -> None:
    with pytest.raises(cdjax.InputError, match=rf"law\.{field}\b"):
        _scene(law=cdjax.ContactLaw(**{field: np.nan}))


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan")])
def test_bad_dt(dt: float) -> None:
    with pytest.raises(cdjax.InputError, match=r"solver\.dt\b"):
        _scene(dt=dt)


@pytest.mark.parametrize(
    "positions",
    [
        [[2.0, 5.0, 1.0], [3.5, 5.0, 1.0]],  # overlap 0.5
        [[0.5, 5.0, 1.0], [9.0, 5.0, 1.0]],  # overlap 0.5 across the periodic x boundary
        [[5.0, 5.0, 3.0], [5.0, 5.0, 3.0]],  # coincident
    ],
)
def test_overlap_at_start(positions: list[list[float]]) -> None:
    with pytest.raises(cdjax.InputError, match=r"overlap"):
        _scene(positions=positions)


def test_overlap_within_tolerance_accepted() -> None:
    # 12 spheres in a 30 × 30 box like the other test files' scenes (shared compiles);
    # spheres 0 and 1 overlap by 5e-4 < overlap_tolerance = 1e-3
    positions = [[2.0, 5.0, 1.0], [3.9995, 5.0, 1.0]] + [[2.5 * k, 15.0, 1.0] for k in range(10)]
    model, state = cdjax.make_scene(positions, box=(30.0, 30.0))
    assert model.n_spheres == 12
    np.testing.assert_allclose(np.asarray(state.position), positions, atol=0)
    with pytest.raises(cdjax.InputError, match=r"spheres 0 and 1 overlap"):
        cdjax.make_scene(positions, box=(30.0, 30.0), overlap_tolerance=1e-4)


def test_floor_penetration() -> None:
    with pytest.raises(cdjax.InputError, match=r"floor"):
        _scene(positions=[[2.0, 5.0, 0.5]])


@pytest.mark.parametrize("box", [(3.9, 10.0), (10.0, 3.9), (1.0, 1.0)])
def test_box_smaller_than_two_diameters(box: tuple[float, float]) -> None:
    with pytest.raises(cdjax.InputError, match=r"box"):
        _scene(positions=[[0.5, 0.5, 1.0]], box=box)


@pytest.mark.filterwarnings("ignore::FutureWarning")  # jax-md's int64 → int32 scatter in tiny boxes
@pytest.mark.parametrize("box", [(4.0, 30.0), (4.15, 30.0), (30.0, 4.1)])
def test_box_smaller_than_twice_the_contact_range(box: tuple[float, float]) -> None:
    # contact range 2R + margin = 2.2: the minimum image is unique only for L >= 4.2
    with pytest.raises(cdjax.InputError, match=r"box"):
        _scene(positions=[[0.5, 0.5, 1.0]], box=box, margin=0.1)


def test_box_uses_largest_radius() -> None:
    with pytest.raises(cdjax.InputError, match=r"box"):
        _scene(positions=[[2.0, 2.0, 2.0]], radius=2.0, box=(7.9, 20.0))


@pytest.mark.parametrize(
    "positions",
    [
        [1.0, 2.0, 3.0],  # 1-d
        [[1.0, 2.0]],  # (1, 2)
        [[1.0, 2.0, 3.0, 4.0]],  # (1, 4)
        np.zeros((0, 3)),  # no spheres
        np.zeros((2, 3, 1)),  # 3-d
        [[1.0, 2.0, np.nan]],  # not finite
    ],
)
def test_bad_positions(positions: Any) -> None:
    with pytest.raises(cdjax.InputError, match=r"positions"):
        _scene(positions=positions)


@pytest.mark.parametrize("margin", [0.05, 0.01, 0.0])
def test_margin_not_above_d_coh(margin: float) -> None:
    with pytest.raises(cdjax.InputError, match=r"margin"):
        _scene(margin=margin, law=cdjax.ContactLaw(d_coh=0.05))


@pytest.mark.parametrize("mass", [0.0, -1000.0])
def test_piston_mass_not_positive(mass: float) -> None:
    with pytest.raises(cdjax.InputError, match=r"piston\.mass"):
        _scene(piston=cdjax.Piston(height=8.0, mass=mass))


def test_piston_negative_load() -> None:
    with pytest.raises(cdjax.InputError, match=r"piston\.load"):
        _scene(piston=cdjax.Piston(height=8.0, load=-1.0))


def test_piston_penetration() -> None:
    with pytest.raises(cdjax.InputError, match=r"piston"):
        _scene(piston=cdjax.Piston(height=1.5))


@pytest.mark.parametrize("mass", [0.0, -1.0, [1.0, 0.0]])
def test_bad_sphere_mass(mass: Any) -> None:
    with pytest.raises(cdjax.InputError, match=r"mass"):
        _scene(mass=mass)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("velocities", np.zeros((3, 3))),
        ("external_force", np.zeros((2, 2))),
        ("velocities", [[np.inf, 0.0, 0.0], [0.0, 0.0, 0.0]]),
    ],
)
def test_bad_per_sphere_arrays(field: str, value: Any) -> None:
    with pytest.raises(cdjax.InputError, match=field):
        _scene(**{field: value})


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("iterations", 0),
        ("iterations", 2.5),
        ("relaxation", 2.0),
        ("relaxation", 0.0),
        ("overlap_correction", 1.5),
        ("acceleration", "anderson"),
    ],
)
def test_bad_solver_settings(field: str, value: float | str) -> None:
    with pytest.raises(cdjax.InputError, match=rf"solver\.{field}\b"):
        _scene(**{field: value})


def test_bad_dtype() -> None:
    with pytest.raises(cdjax.InputError, match=r"solver\.dtype"):
        _scene(dtype=np.int32)


@pytest.mark.skip(reason="needs a process with jax_enable_x64 off; conftest enables it at import")
def test_float64_without_x64() -> None:  # pragma: no cover
    raise AssertionError


def _invalid(p: Param) -> Any:
    """A value that parameter ``p``'s declaration rejects."""
    if p.kind is bool:
        return "yes"
    if isinstance(p.kind, type) and issubclass(p.kind, enum.Enum):
        return "no-such-choice"
    if p.interval is not None and p.interval.low > -math.inf:
        return p.interval.low - 1.0
    if p.interval is not None and p.interval.high < math.inf:
        return p.interval.high + 1.0
    return float("nan")


SCHEMA = [("law", cdjax.ContactLaw, n, p) for n, p in params_of(cdjax.ContactLaw)] + [
    ("solver", cdjax.SolverOptions, n, p) for n, p in params_of(cdjax.SolverOptions)
]


@pytest.mark.parametrize(
    ("section", "cls", "name", "param"), SCHEMA, ids=[f"{s}.{n}" for s, _, n, _ in SCHEMA]
)
def test_every_parameter_is_rejected_under_its_key_from_toml_and_api(
    section: str, cls: type, name: str, param: Param
) -> None:
    """One declaration per parameter: a bad value is rejected naming ``section.name``
    whether it comes from a TOML config or from ``make_scene``."""
    bad = _invalid(param)
    key = rf"\b{section}\.{name}\b"
    with pytest.raises(cdjax.InputError, match=key):
        cfgmod.from_dict(compaction.CompactionConfig, {section: {name: bad}})
    with pytest.raises(cdjax.InputError, match=key):
        if section == "law":
            _scene(law=cls(**{name: bad}))
        else:
            _scene(**{name: bad})


@pytest.mark.parametrize("config_class", [compaction.CompactionConfig, sweep.SweepConfig, fit.FitConfig])
def test_every_config_key_is_a_declared_parameter(config_class: type) -> None:
    """Each TOML key is a :class:`cdjax.params.Param` (unit, meaning, check) or a table."""

    def walk(obj: Any, where: str) -> None:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, f"{where}{f.name}.")
            else:
                assert "param" in f.metadata, f"{where}{f.name} is not declared with a Param"
                p = f.metadata["param"]
                assert p.unit and p.doc, f"{where}{f.name} has no unit or meaning"
                assert p.check(f"{where}{f.name}", value) == value  # the default is valid

    walk(config_class(), "")
