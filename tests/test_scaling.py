"""The paper's experiment per unit area (README "Large scenes"): ``scene.areal_density``
and ``piston.mass_per_area`` give the paper's scene at 25R × 25R exactly and keep N/L²,
the pressure and the piston's mass per area in a larger box; the alternatives exclude
each other and a command-line override wins over the file's alternative."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

import cdjax
from cdjax import compaction, sweep
from cdjax import config as cfgmod
from cdjax.io.common import atomic_h5, write_header

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.toml"


def paper(*overrides: str) -> compaction.CompactionConfig:
    return cfgmod.load(compaction.CompactionConfig, PAPER, overrides)[0]


def test_per_area_paper_config_is_the_papers_scene_exactly():
    """At L = 25R: N = 1015, M = 1000 ρR³, F = 625/400 F_coh — the same floats as the
    explicit numbers, so the model and its deposit are those of the explicit config."""
    per_area = paper()
    explicit = paper("scene.n_particles=1015", "piston.mass=1000.0")
    assert per_area.scene.n_particles is None and per_area.piston.mass is None  # per area
    assert explicit.scene.areal_density is None and explicit.piston.mass_per_area is None
    assert (per_area.n_particles, per_area.piston_mass, per_area.load) == (1015, 1000.0, 625 / 400)
    small = ("scene.box=[8.0, 8.0]",)  # the same comparison on a scene small enough to build
    a = paper(*small, "scene.areal_density=1.0")
    b = paper(*small, "scene.n_particles=64", "piston.mass_per_area=1.6")
    model_a, state_a = compaction.build(a)
    model_b, state_b = compaction.build(b)
    assert a.n_particles == b.n_particles == 64
    assert float(model_a.piston_inv_mass) == float(model_b.piston_inv_mass) == 1.0 / (1.6 * 64)
    np.testing.assert_array_equal(np.asarray(state_a.position), np.asarray(state_b.position))


@pytest.mark.parametrize("side", [50.0, 100.0, 200.0, 400.0])
def test_a_larger_box_keeps_density_pressure_and_mass_per_area(side: float):
    c = paper(f"scene.box=[{side}, {side}]")
    area = side * side
    assert c.n_particles == round(1015 * area / 625)  # 4060, 16240, 64960, 259840
    assert c.n_particles / area == pytest.approx(1015 / 625, rel=1e-12)
    assert c.piston_mass / area == pytest.approx(1000 / 625, rel=1e-12)
    assert c.load / area == c.piston.pressure  # the paper's p, so F/M is the paper's
    assert c.load / c.piston_mass == pytest.approx(paper().load / paper().piston_mass, rel=1e-12)


def test_the_alternatives_exclude_each_other():
    text = PAPER.read_text().replace("mass_per_area = 1.6", "mass_per_area = 1.6\nmass = 1000.0")
    data = __import__("tomllib").loads(text)
    with pytest.raises(cdjax.InputError, match=r"piston\.mass and piston\.mass_per_area .*give one"):
        cfgmod.from_dict(compaction.CompactionConfig, data)
    with pytest.raises(cdjax.InputError, match=r"scene\.areal_density and scene\.n_particles"):
        paper("scene.n_particles=2030", "scene.areal_density=3.0")


def test_an_override_wins_over_the_files_alternative():
    """``--set scene.n_particles=2030`` on the per-area paper config: twice as deep a
    deposit in the paper's box (the depth check of the finite-size study)."""
    deep = paper("scene.n_particles=2030")
    assert deep.n_particles == 2030 and deep.scene.areal_density is None
    heavy = paper("piston.mass=2000.0")
    assert heavy.piston_mass == 2000.0 and heavy.piston.mass_per_area is None


def test_a_grid_over_the_mass_overrides_the_mass_per_area():
    grid = cfgmod.load(sweep.SweepConfig, PAPER, ["sweep.mass=[500.0, 2000.0]"])[0]
    masses = [sweep.scene_config(grid, v, 0).piston_mass for v in sweep.grid_points(grid)]
    assert masses == [500.0, 2000.0]
    per_area = cfgmod.load(sweep.SweepConfig, PAPER, ["sweep.mass_per_area=[0.8, 3.2]"])
    assert [sweep.scene_config(per_area[0], v, 0).piston_mass for v in sweep.grid_points(per_area[0])] == [
        500.0,
        2000.0,
    ]


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("scene.areal_density=0.0005", r"scene\.areal_density"),
        ("scene.box=[4.0, 25.0]", r"scene\.box"),
        ("piston.mass_per_area=-1.0", r"piston\.mass_per_area"),
        ("scene.areal_density=-1.0", r"scene\.areal_density"),
    ],
)
def test_bad_scene_sizes_are_refused_naming_the_key(override: str, key: str):
    with pytest.raises(cdjax.InputError, match=key):
        paper(override)


def test_a_per_area_run_file_records_the_numbers_it_implies(tmp_path: Path):
    c = paper("scene.box=[8.0, 8.0]", "scene.areal_density=1.0", "solver.dtype=float64")
    path = tmp_path / "h.h5"
    with atomic_h5(path) as f:
        write_header(f, c, cfgmod.dumps(c), "running")
    with h5py.File(path) as f:
        assert f.attrs["n_particles"] == 64
        assert f["config"].attrs["scene.n_particles"] == 64
        assert f["config"].attrs["piston.mass"] == pytest.approx(1.6 * 64)
        assert "piston.mass_per_area" in f["config"].attrs and "scene.areal_density" in f["config"].attrs


# slow (20 s from a fresh clone): with the long checks, which CI runs
@pytest.mark.slow
def test_contact_keys_widen_above_46338_spheres():
    """A square layer of 216 × 216 touching spheres on the floor (N = 46 656: the keys
    i·(N+2) + j pass 2³¹): every contact is found with int64 keys — 2N sphere pairs and N
    floor contacts, each decoded pair at centre distance 2R — and nothing moves."""
    from cdjax import model as model_module
    from cdjax import simulate

    assert model_module.key_dtype(46338) == np.int32 and model_module.key_dtype(46339) == np.int64
    side = 216
    ij = np.stack(np.meshgrid(np.arange(side), np.arange(side), indexing="ij"), -1).reshape(-1, 2)
    x = np.concatenate([2.0 * ij + 1.0, np.ones((len(ij), 1))], axis=1)
    model, state = cdjax.make_scene(
        x, box=(2.0 * side, 2.0 * side), solver=cdjax.SolverOptions(dtype="float64")
    )
    after, _ = simulate.advance(model, state, 2)
    c = after.contacts
    assert c.key.dtype == np.int64
    keys = np.asarray(c.key)[np.asarray(c.valid)]
    n = model.n_spheres
    i, j = keys // (n + 2), keys % (n + 2)
    pairs = j < n
    assert pairs.sum() == 2 * n and (j[~pairs] == n).sum() == n and np.all(np.diff(keys) > 0)
    d = x[j[pairs]] - x[i[pairs]]
    d[:, :2] -= 2.0 * side * np.round(d[:, :2] / (2.0 * side))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 2.0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(after.position), x, atol=1e-9)


def test_a_scene_too_large_for_the_machine_is_refused_naming_the_key():
    """N whose measured memory need (1.2 GB + 17 kB per sphere in float64) passes 80% of
    the machine's memory is refused before anything is built."""
    have = compaction.physical_memory()
    if have is None:
        pytest.skip("the OS does not report its memory")
    side = float(np.ceil(np.sqrt(have / 1.7e4 / 1.624))) + 10.0
    with pytest.raises(cdjax.InputError, match=r"scene\.areal_density: N = \d+ spheres need about"):
        paper(f"scene.box=[{side}, {side}]")
    with pytest.raises(cdjax.InputError, match=r"scene\.n_particles"):
        paper(f"scene.n_particles={int(have / 1.7e4)}")
    assert paper("scene.box=[400.0, 400.0]").n_particles == 259840  # 5.6 GB: fits 24 GB


def test_slab_porosity_of_a_simple_cubic_lattice_is_exact():
    """Spheres on a cubic lattice of spacing 2R: any slab of whole periods holds π/6 of
    solid, whatever its offset (caps included); a slab between layers cut mid-sphere too."""
    from cdjax.geometry import slab_porosity

    ij = np.stack(np.meshgrid(np.arange(4), np.arange(4), np.arange(10), indexing="ij"), -1).reshape(-1, 3)
    x = 2.0 * ij + 1.0
    for low in (2.0, 2.3, 5.7):
        assert slab_porosity(x, (8.0, 8.0), low, low + 6.0) == pytest.approx(1.0 - np.pi / 6.0, rel=1e-12)
