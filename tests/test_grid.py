"""Sweeps over N-dimensional grids of any law or load parameter: axes, zipped axes, the
parameters' way into each scene, the file layout, and physics the grid exposes."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from scenes import TINY_COMPACTION

from cdjax import config as cfgmod
from cdjax import io, report, sweep
from cdjax.params import InputError

BASE = TINY_COMPACTION

#: μ × three zipped (μ_t, μ_n) pairs × two zipped (p, dt) pairs × 2 seeds = 24 scenes.
GRID = """
[sweep]
pressure = [0.01, 0.04]
dt = [0.2, 0.1]
mu = [0.0, 0.3]
mu_t = [0.0, 1.0, 0.0]
mu_n = [0.0, 0.0, 1.0]
zip = ["mu_t,mu_n", "pressure,dt"]
seeds = 2
"""


def grid(text: str = GRID, **overrides: str) -> sweep.SweepConfig:
    data = cfgmod.tomllib.loads(BASE + text)
    for k, v in overrides.items():
        cfgmod.set_key(data, f"{k}={v}")
    return cfgmod.from_dict(sweep.SweepConfig, data)


def test_axes_shape_order_and_scene_parameters():
    config = grid()
    axes = config.sweep.axes
    # axis order is GRID_PARAMETERS' (law, then piston, then solver), not the TOML's
    assert [a.names for a in axes] == [("mu",), ("mu_t", "mu_n"), ("pressure", "dt")]
    assert config.shape == (2, 3, 2, 2) and config.n_scenes == 24
    pts = sweep.points(config)
    # C order over (μ, pair, (p, dt), seed)
    b = ((1 * 3 + 2) * 2 + 1) * 2 + 0
    assert pts[b].values == {"mu": 0.3, "mu_t": 0.0, "mu_n": 1.0, "pressure": 0.04, "dt": 0.1}
    assert pts[b].seed == 3
    one = sweep.scene_configs(config)[b]
    assert (one.law.mu, one.law.mu_t, one.law.mu_n) == (0.3, 0.0, 1.0)
    assert one.piston.pressure == 0.04 and one.solver.dt == 0.1 and one.scene.seed == 3
    assert one.piston.mass == config.piston.mass and one.law.d_coh == config.law.d_coh
    # every gridded parameter is a model array leaf: one compiled program for all scenes
    assert set(sweep.GRID_PARAMETERS) == {f for f in sweep.GridConfig.__dataclass_fields__} - {"zip", "seeds"}


def test_off_grid_parameters_come_from_their_sections():
    config = grid("[sweep]\nmu_n = [0.0, 0.5]\nseeds = 1\n", **{"law.mu_t": "0.4", "law.mu": "0.2"})
    assert config.shape == (2, 1)
    for c in sweep.scene_configs(config):
        assert c.law.mu_t == 0.4 and c.law.mu == 0.2
    assert [c.law.mu_n for c in sweep.scene_configs(config)] == [0.0, 0.5]
    assert sweep.rows_of(config).rolling and sweep.rows_of(config).torsion
    # no axis at all: seed replicates of one point; [] takes an axis off the grid
    assert grid("[sweep]\nseeds = 3\n").shape == (3,)
    dropped = {"sweep.mu": "[]", "sweep.mu_t": "[]", "sweep.mu_n": "[]", "sweep.zip": '["pressure,dt"]'}
    assert grid(**dropped).shape == (2, 2)


def test_cross_section_checks_run_at_every_grid_point():
    """d_coh on the grid is checked against the margin point by point (the [law] value is
    then not used), and so is the piston's speed cap against each point's dt·F/M."""
    with pytest.raises(InputError, match=r"grid point .*sweep\.d_coh = 0\.5.*solver\.margin"):
        grid("[sweep]\nd_coh = [0.01, 0.5]\n")
    config = grid("[sweep]\nd_coh = [0.01, 0.05]\n", **{"law.d_coh": "0.5"})
    assert config.shape == (2, 4)
    # dt·F/M = 0.2 · p · 49 / 10: 0.0098 at p = 0.01, 0.98 at p = 1
    with pytest.raises(InputError, match=r"sweep\.pressure = 1.*piston\.max_speed"):
        grid("[sweep]\npressure = [0.01, 1.0]\n", **{"piston.max_speed": "0.05"})


SIGMAS = ("sigma_zz", "sigma_zz_plus", "sigma_zz_minus")


def test_points_found_by_value_on_and_off_the_grid():
    """A mu_t-only grid fixes (μ_t, μ_n) through [law] mu_n: the Fig. 5 numbers exist."""
    mu_t = np.array([0.0, 1.0])
    e = np.array([[0.6, 0.62], [0.8, 0.82]])
    data = report.SweepData(
        (("mu_t",),),
        {"mu_t": mu_t},
        {"porosity": e, "blocked": np.ones(e.shape, bool), **{k: np.ones(e.shape) for k in SIGMAS}},
        {"config": "[scene]\nn_particles = 24\n[law]\nmu_n = 0.0\nmu = 0.3\n"},
    )
    assert data.index(mu_t=1.0, mu_n=0.0) == (1,) and data.index(mu_t=1.0, mu_n=0.5) is None
    assert data.index(mu_t=1.0, d_coh=0.05) is None  # not in the stored config: unknown
    s = report.summary(data)
    assert s["E1_10"] == pytest.approx(0.2) and s["E1_10_sem"] == pytest.approx(0.0, abs=1e-12)


def test_config_round_trip_keeps_the_grid():
    config = grid()
    again = cfgmod.from_dict(sweep.SweepConfig, cfgmod.tomllib.loads(cfgmod.dumps(config)))
    assert again == config and again.sweep.axes == config.sweep.axes


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            '[sweep]\nmu = [0.1]\nzip = ["mu,mu_t"]\n',
            r"sweep\.zip\[0\] names 'mu_t', which \[sweep\] does not list",
        ),
        ('[sweep]\nmu = [0.1]\nzip = ["mu,mass_x"]\n', r"'mass_x', not a grid parameter"),
        ('[sweep]\nmu = [0.1]\nzip = ["mu"]\n', r"names one parameter"),
        ('[sweep]\nmu = [0.1, 0.2]\nmu_t = [0.0]\nzip = ["mu,mu_t"]\n', r"differ in length"),
        (
            "[sweep]\nmu = [0.1, 0.2]\nmu_t = [0.0, 1.0]\nd_coh = [0.01, 0.02]\n"
            'zip = ["mu,mu_t", "mu_t,d_coh"]\n',
            r"in two groups",
        ),
        (
            '[sweep]\nmu_t = [0.0, 0.0]\nmu_n = [1.0, 1.0]\nzip = ["mu_t,mu_n"]\n',
            r"mu_t,mu_n lists a grid point twice",
        ),
        ("[sweep]\npressure = [0.01, -1.0]\n", r"sweep\.pressure\[1\] must be > 0"),
        ("[sweep]\nmu_q = [0.1]\n", r"unknown config key 'sweep\.mu_q'"),
        ("[sweep]\nmu_t = [0.0, 1.0, 0.0]\n", r"sweep\.mu_t lists a grid point twice"),
        ("[sweep]\nmu_t = [0.1, 0.1000000000001]\n", r"sweep\.mu_t lists a grid point twice"),
        ('[sweep]\nmu = [0.1]\nmu_t = [0.0]\nzip = ["mu,mu"]\n', r"names 'mu' twice"),
    ],
)
def test_grid_errors_name_the_key(text: str, message: str):
    with pytest.raises(InputError, match=message):
        grid(text)


# The tests of a run grid (its sweep ≈ 50 s from a fresh clone) are slow: with the long
# checks, which CI runs.
@pytest.fixture(scope="module")
def ran(tmp_path_factory: pytest.TempPathFactory) -> tuple[sweep.SweepConfig, dict, object]:
    config = grid()
    models, states, initial = sweep.build_sweep(config)
    states, progress = sweep.run(config, models, states, sweep.new_progress(config))
    path = tmp_path_factory.mktemp("grid") / "grid.h5"
    res = sweep.save(path, config, BASE + GRID, models, states, progress, initial)
    return config, res, path


@pytest.mark.slow
def test_frictionless_sliding_decouples_the_torques(ran):
    """μ = 0: no tangential impulse, so no torque on translation: the rolling and
    torsion laws act on the angular velocities alone and the packing is the same,
    whatever μ_t, μ_n.  With μ > 0 they do matter."""
    _, res, _ = ran
    e = res["porosity"]  # (μ, pair, (p, dt), seed)
    for k in (1, 2):
        np.testing.assert_allclose(e[0, k], e[0, 0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(res["piston_height"][0, k], res["piston_height"][0, 0], rtol=0, atol=1e-12)
    assert np.all(e[1, 1] - e[1, 0] > 0.02)  # rolling friction with sliding friction: looser


@pytest.mark.slow
def test_stresses_in_units_of_each_scenes_pressure(ran):
    """Blocked scenes carry their own load: σ_zz = p within the rest criterion's force
    balance (a normalisation by the sweep's [piston] pressure would be off by 4 at p = 0.04)."""
    config, res, _ = ran
    blocked = res["blocked"]
    assert blocked[:, :, 1].sum() >= 6 and blocked[:, :, 0].sum() >= 6
    np.testing.assert_allclose(res["sigma_zz"][blocked], 1.0, atol=config.rest.force_balance + 0.02)


@pytest.mark.slow
def test_file_layout_and_report_of_an_nd_grid(ran, tmp_path):
    config, res, path = ran
    with h5py.File(path) as f:
        assert f.attrs["format"] == "cdjax.sweep/2"
        assert list(f.attrs["axes"]) == ["mu", "mu_t,mu_n", "pressure,dt"]
        np.testing.assert_array_equal(f["mu_n"][:], [0.0, 0.0, 1.0])
        np.testing.assert_array_equal(f["dt"][:], [0.2, 0.1])
        assert f["porosity"].shape == config.shape
        s = f["series/scene_021"].attrs  # (μ 0.3, pair 2, (p, dt) 0, seed 4)
        assert (s["mu"], s["mu_n"], s["pressure"], s["seed"]) == (0.3, 1.0, 0.01, 4)
    data = report.load(path)
    assert data.axes == (("mu",), ("mu_t", "mu_n"), ("pressure", "dt"))
    np.testing.assert_array_equal(
        data.at("porosity", mu=0.3, mu_t=1.0, mu_n=0.0, pressure=0.04, dt=0.1), res["porosity"][1, 1, 1]
    )
    written = {p.name for p in report.report(path, tmp_path)}
    assert written == {"points.md", "summary.json", "interactions.md", "grid.png"}


@pytest.mark.slow
def test_version_1_sweep_files_still_read(ran, tmp_path):
    """A file of format "cdjax.sweep" (no ``axes``: the μ_t × μ_n grid) reads as before."""
    _, res, _ = ran
    old = tmp_path / "v1.h5"
    with h5py.File(old, "w") as f:
        f.attrs.update({"format": "cdjax.sweep", "config": "[scene]\nn_particles = 24\n"})
        f.create_dataset("mu_t", data=[0.0, 1.0])
        f.create_dataset("mu_n", data=[0.0, 0.5, 1.0])
        f.create_dataset("seeds", data=[0, 1])
        f.create_dataset("checkpoint/indices", data=np.arange(12))
        for name in sweep.GRID_FIELDS:
            f.create_dataset(name, data=res[name][:, :, 0].reshape(2, 3, 2))
    with io.open_file(old, "sweep") as f:
        assert io.sweep_axes(f) == [("mu_t",), ("mu_n",)]
    data = report.load(old)
    assert data.fields["porosity"].shape == (2, 3, 2)
    assert "fig5.png" in {p.name for p in report.report(old, tmp_path / "rep")}
