"""The compaction experiment end to end on a small system: blocking, force balance,
HDF5 output, atomic writes, checkpoint/resume, configs and the CLI."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import h5py
import numpy as np
import pytest

import cdjax
from cdjax import compaction, io, study
from cdjax import config as cfgmod
from cdjax.cli import main

SMALL = {
    "scene": {"n_particles": 60, "box": [8.0, 8.0], "seed": 2},
    "law": {"mu_t": 0.3, "mu_n": 0.3},
    "solver": {"dtype": "float64"},
    "rest": {"window": 20.0, "max_time": 3000.0},
    "output": {"chunk": 200, "series_every": 10, "checkpoint_minutes": 60.0},
}


def small_config(**changes) -> compaction.CompactionConfig:
    data = {k: dict(v) for k, v in SMALL.items()}
    for key, value in changes.items():
        section, name = key.split("__")
        data.setdefault(section, {})[name] = value
    return cfgmod.from_dict(compaction.CompactionConfig, data)


@pytest.fixture(scope="module")
def blocked_run():
    config = small_config()
    model, state = compaction.build(config)
    state, progress = compaction.run(config, model, state, compaction.Progress())
    return config, model, state, progress


def test_small_compaction_blocks_with_force_balance(blocked_run):
    """In the blocked state the total σ_zz (mean over the rest window) equals the piston
    pressure p within the criterion's force tolerance, and the verdict says why it stopped."""
    config, model, state, progress = blocked_run
    assert progress.blocked and progress.finished
    r = compaction.measurements(model, state, config.piston.pressure, progress)
    v = progress.verdict
    assert v.blocked and v.time == pytest.approx(progress.steps * float(model.solver.dt))
    assert abs(r["sigma_zz"] - 1.0) < config.rest.force_balance + 1e-3
    np.testing.assert_allclose(r["sigma_zz_plus"] + r["sigma_zz_minus"], r["sigma_zz"], rtol=1e-12)
    # the window mean of σ_zz is the mean support over the area (momentum balance)
    np.testing.assert_allclose(r["sigma_zz"], 1.0 + v.support_error, atol=2e-3)
    initial = compaction.deposit_porosity(compaction.deposit(config), config.scene.box)
    assert 0.3 < r["porosity"] < initial  # compacted, not collapsed to nothing
    assert abs(v.piston_drift) < config.rest.piston_drift
    assert v.contact_drift < config.rest.contact_drift and v.n_moving_contacts == 0
    assert v.window_start <= v.time - config.rest.window + 1e-9
    series = progress.series.arrays()
    assert np.all(np.diff(series["time"]) > 0)
    np.testing.assert_allclose(series["time"][-1], progress.steps * float(model.solver.dt))


@pytest.mark.slow
def test_not_blocked_is_reported_as_such():
    config = small_config(rest__max_time=40.0)
    model, state = compaction.build(config)
    _, progress = compaction.run(config, model, state, compaction.Progress())
    assert progress.finished and not progress.blocked
    assert progress.steps == 400
    assert progress.verdict is not None and progress.verdict.failed(config.rest)


def test_interrupted_and_resumed_run_is_bitwise_identical(blocked_run, tmp_path: Path):
    config, _, reference, ref_progress = blocked_run
    text = cfgmod.dumps(config)
    initial = compaction.deposit(config)
    model, state = compaction.build(config, initial)
    path = tmp_path / "run.h5"
    chunks = {"n": 0}

    def stop() -> bool:
        chunks["n"] += 1
        return chunks["n"] == 3

    def checkpoint(st, pr):
        compaction.save(path, config, text, model, initial, st, pr)

    state, progress = compaction.run(
        config, model, state, compaction.Progress(), checkpoint=checkpoint, stop=stop
    )
    assert not progress.finished and progress.steps == 3 * config.output.chunk
    with h5py.File(path) as f:
        assert f.attrs["status"] == "interrupted"
    # a fresh process would do exactly this:
    stored = study.resume(path, study.Kind.COMPACTION)
    config2, (model2, state2), progress2 = stored.config, study.scene(stored), stored.progress.scenes[0]
    assert config2 == config and np.array_equal(stored.initial[0], initial)
    state2, progress2 = compaction.run(config2, model2, state2, progress2)
    assert progress2.blocked and progress2.steps == ref_progress.steps
    for name in ("position", "velocity", "angular_velocity", "piston_height"):
        assert np.array_equal(np.asarray(getattr(state2, name)), np.asarray(getattr(reference, name))), name
    assert progress2.series.piston_height == ref_progress.series.piston_height


def test_result_file_layout_and_atomic_write(blocked_run, tmp_path: Path):
    config, model, state, progress = blocked_run
    path = tmp_path / "out.h5"
    initial = compaction.deposit(config)
    results = compaction.save(path, config, cfgmod.dumps(config), model, initial, state, progress)
    assert not (tmp_path / "out.h5.tmp").exists()
    with h5py.File(path) as f:
        assert f.attrs["format"] == "cdjax.compaction" and f.attrs["status"] == "blocked"
        assert f.attrs["cdjax_version"] == cdjax.__version__
        assert f["config"].attrs["scene.n_particles"] == 60
        assert f["initial/positions"].shape == (60, 3) and f["final/positions"].shape == (60, 3)
        for name in ("i", "j", "normal", "gap", "normal_force", "force", "torsion", "rolling", "branch"):
            assert name in f["final/contacts"]
        for name in ("time", "piston_height", "piston_velocity", "porosity", "kinetic_energy", "n_contacts"):
            assert len(f["series"][name]) == len(progress.series.time)
        for name in ("porosity", "sigma_zz", "sigma_zz_plus", "sigma_zz_minus", "coordination", "blocked"):
            assert name in f["results"].attrs
        assert f["results"].attrs["sigma_zz"] == pytest.approx(results["sigma_zz"])
        np.testing.assert_allclose(f["results/sigma"][2, 2], results["sigma_zz"])
    assert compaction.read_config(path)[0] == config
    # a write that fails half-way leaves the previous file untouched
    before = path.read_bytes()
    with pytest.raises(RuntimeError), io.atomic_h5(path) as f:
        f.create_dataset("x", data=[1])
        raise RuntimeError("crash while writing")
    assert path.read_bytes() == before and not (tmp_path / "out.h5.tmp").exists()


def test_config_rejects_unknown_keys_and_bad_values(tmp_path: Path):
    with pytest.raises(cdjax.InputError, match=r"law\.mu_x"):
        cfgmod.from_dict(compaction.CompactionConfig, {"law": {"mu_x": 1.0}})
    with pytest.raises(cdjax.InputError, match=r"'sceen'"):
        cfgmod.from_dict(compaction.CompactionConfig, {"sceen": {}})
    with pytest.raises(cdjax.InputError, match=r"law\.mu_t"):
        cfgmod.from_dict(compaction.CompactionConfig, {"law": {"mu_t": -1.0}})
    with pytest.raises(cdjax.InputError, match=r"solver\.dt"):
        cfgmod.from_dict(compaction.CompactionConfig, {"solver": {"dt": "fast"}})
    with pytest.raises(cdjax.InputError, match=r"scene\.box"):
        cfgmod.from_dict(compaction.CompactionConfig, {"scene": {"box": [1.0]}})
    with pytest.raises(cdjax.InputError, match=r"solver\.dtype"):
        cfgmod.from_dict(compaction.CompactionConfig, {"solver": {"dtype": "float16"}})
    p = tmp_path / "c.toml"
    p.write_text("[law]\nmu_t = 0.5\n")
    cfg, text = cfgmod.load(compaction.CompactionConfig, p, ["law.mu_n=0.25", "scene.seed=3"])
    assert (cfg.law.mu_t, cfg.law.mu_n, cfg.scene.seed) == (0.5, 0.25, 3)
    assert "law.mu_n=0.25" in text


@pytest.mark.parametrize("name", ["paper.toml", "quick.toml"])
def test_shipped_configs_load(name: str):
    root = Path(__file__).resolve().parents[1]
    cfg, _ = cfgmod.load(compaction.CompactionConfig, root / "configs" / name)
    if name == "paper.toml":
        assert cfg.n_particles == 1015 and cfg.scene.box == (25.0, 25.0)
        assert (cfg.law.mu, cfg.deposit.capture_radius, cfg.piston_mass) == (0.3, 3.0, 1000.0)
        assert cfg.piston.pressure == pytest.approx(1 / 400)
    text = (root / "configs" / name).read_text()
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            assert "[" in line.split("#")[-1], f"{name}: no unit in the comment of: {line}"


def test_cli_compact_and_render(tmp_path: Path, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(cfgmod.dumps(small_config(scene__n_particles=20, scene__box=[6.0, 6.0])))
    out = tmp_path / "tiny.h5"
    code = main(["compact", str(cfg), "--out", str(out), "--set", "rest.max_time=60.0"])
    printed = capsys.readouterr().out
    assert code in (0, 3)  # blocked, or honestly not blocked after 60 τ
    assert "porosity" in printed and "steps/s" in printed
    with h5py.File(out) as f:
        assert f["config"].attrs["rest.max_time"] == 60.0
    assert main(["render", str(out), "--out", str(tmp_path / "pics")]) == 0
    xyz = (tmp_path / "pics" / "final.xyz").read_text().splitlines()
    assert xyz[0] == "20" and 'pbc="T T F"' in xyz[1] and len(xyz) == 22
    assert (tmp_path / "pics" / "configurations.png").stat().st_size > 1000
    assert main(["compact", str(cfg)]) == 2  # no --out: a clear error, exit code 2


def test_dataclass_configs_are_frozen():
    cfg = small_config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.law = None  # type: ignore[misc]
