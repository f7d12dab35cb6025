"""make_scene rejects bad input with an InputError naming the field."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import cdjax

BOX = (10.0, 10.0)
TWO = [[2.0, 5.0, 1.0], [5.0, 5.0, 1.0]]  # two unit spheres, gap 1, resting on the floor


def _scene(**kw: Any) -> None:
    args: dict[str, Any] = {"positions": TWO, "box": BOX}
    args.update(kw)
    cdjax.make_scene(args.pop("positions"), **args)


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
    with pytest.raises(cdjax.InputError, match=r"\bdt\b"):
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
    with pytest.raises(cdjax.InputError, match=field):
        _scene(**{field: value})


def test_bad_dtype() -> None:
    with pytest.raises(cdjax.InputError, match=r"dtype"):
        _scene(dtype=np.int32)


@pytest.mark.skip(reason="needs a process with jax_enable_x64 off; conftest enables it at import")
def test_float64_without_x64() -> None:  # pragma: no cover
    raise AssertionError
