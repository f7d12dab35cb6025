"""The batched sweep: scene layout, per-scene freezing, checkpoint/resume, file layout."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest
from scenes import TINY_COMPACTION

from cdjax import batch, compaction, io, study, sweep
from cdjax import config as cfgmod
from cdjax.params import InputError

TINY = (
    TINY_COMPACTION
    + """
[sweep]
mu_t = [0.0, 1.0]
mu_n = [0.0]
seeds = 2
"""
)


def tiny(**overrides: str) -> tuple[sweep.SweepConfig, str]:
    data = cfgmod.tomllib.loads(TINY)
    for k, v in overrides.items():
        cfgmod.set_key(data, f"{k}={v}")
    return cfgmod.from_dict(sweep.SweepConfig, data), TINY


def test_scene_order_and_single_scene_config():
    config, _ = tiny()
    labels = [(p.values["mu_t"], p.values["mu_n"], p.seed) for p in sweep.points(config)]
    assert labels == [(0.0, 0.0, 3), (0.0, 0.0, 4), (1.0, 0.0, 3), (1.0, 0.0, 4)]
    single = sweep.scene_config(config, {"mu_t": 1.0, "mu_n": 0.0}, 4)
    assert single.law.mu_t == 1.0 and single.scene.seed == 4 and single.piston == config.piston
    rows = sweep.rows_of(config)
    assert rows.rolling and not rows.torsion  # the grid's union: μ_n = 0 everywhere


def test_grid_validation():
    with pytest.raises(InputError, match=r"sweep\.mu_t"):
        tiny(**{"sweep.mu_t": "[0.1, 0.1]"})
    with pytest.raises(InputError, match=r"sweep\.seeds"):
        tiny(**{"sweep.seeds": "0"})


@pytest.mark.slow
def test_batched_scene_equals_its_single_run():
    """A scene of the batch equals ``cdjax compact`` of its scene_config with the same rows
    (chunks, rest monitor and series included)."""
    config, _ = tiny()
    models, states, initial = sweep.build_sweep(config)
    progress = sweep.new_progress(config)
    states, progress = sweep.run(config, models, states, progress)
    b = 2  # (μ_t, μ_n, seed) = (1, 0, 3)
    single = sweep.scene_configs(config)[b]
    model, state = compaction.build(single, initial[b], rows=sweep.rows_of(config))
    state, alone = compaction.run(single, model, state, compaction.Progress())
    got = batch.take(states, b)
    assert progress.scenes[b].steps == alone.steps and progress.scenes[b].blocked == alone.blocked
    np.testing.assert_allclose(np.asarray(got.position), np.asarray(state.position), atol=1e-10)
    np.testing.assert_allclose(
        progress.scenes[b].series.piston_height, alone.series.piston_height, atol=1e-10
    )


@pytest.mark.slow
def test_resume_is_bitwise_and_file_layout(tmp_path):
    """Interrupt after one chunk, write, load, go on: the same as an uninterrupted sweep."""
    config, text = tiny()
    models, states, initial = sweep.build_sweep(config)
    ref_states, ref = sweep.run(config, models, states, sweep.new_progress(config))

    path = tmp_path / "sweep.h5"
    calls = {"n": 0}

    def stop() -> bool:
        calls["n"] += 1
        return True

    _, cut = sweep.run(
        config,
        models,
        states,
        sweep.new_progress(config),
        stop=stop,
        checkpoint=lambda s, p: sweep.save(path, config, text, models, s, p, initial),
    )
    assert calls["n"] == 1 and not cut.finished
    with h5py.File(path) as f:
        assert f.attrs["format"] == "cdjax.sweep/2" and f.attrs["status"] == "interrupted"
        assert f["porosity"].shape == (2, 1, 2)
    # a version-1 file (format "cdjax.sweep", no axes) of the same checkpoint resumes the same
    old = tmp_path / "v1.h5"
    shutil.copy(path, old)
    with h5py.File(old, "a") as f:
        f.attrs["format"] = "cdjax.sweep"
        del f.attrs["axes"]
    r1 = study.resume(old, study.Kind.SWEEP)
    states1, _ = sweep.run(r1.config, r1.models, r1.states, r1.progress)
    np.testing.assert_array_equal(np.asarray(states1.position), np.asarray(ref_states.position))
    r2 = study.resume(path, study.Kind.SWEEP)
    assert r2.config == config
    models2 = r2.models
    states2, progress2 = sweep.run(r2.config, models2, r2.states, r2.progress)
    np.testing.assert_array_equal(np.asarray(states2.position), np.asarray(ref_states.position))
    assert [p.steps for p in progress2.scenes] == [p.steps for p in ref.scenes]
    assert [p.series.porosity for p in progress2.scenes] == [p.series.porosity for p in ref.scenes]

    res = sweep.save(path, config, text, models2, states2, progress2, initial)
    with h5py.File(path) as f:
        for name in (
            "porosity",
            "sigma_zz",
            "sigma_zz_plus",
            "sigma_zz_minus",
            "blocked",
            "steps",
            "sim_time",
            "initial_porosity",
        ):
            assert f[name].shape == (2, 1, 2), name
        np.testing.assert_array_equal(f["mu_t"][:], [0.0, 1.0])
        for name in ("config", "cdjax_version", "wall_time_s", "device", "dtype"):
            assert name in f.attrs
        assert f.attrs["status"] == "finished"
    # the scenes' series as the studies read them (io.read_sweep_series), scene b at b
    stored = io.read_sweep_series(path, ("porosity",))
    assert stored.shape == (2, 1, 2) and list(stored.scenes) == [0, 1, 2, 3]
    for scene, p in zip(stored.scenes.values(), progress2.scenes, strict=True):
        np.testing.assert_array_equal(scene.arrays["porosity"], p.series.porosity)
    assert io.read_status(path, "sweep") == "finished"
    # physics: a finished scene's packing carries the load (σ_zz = p within the rest
    # criterion's 1%, up to the inertia left), and compaction lowered the porosity
    done = res["blocked"]
    assert done[0, 0].all()  # (0, 0) blocks well within 300 τ; μ_t = 1 creeps on
    assert np.all(np.abs(res["sigma_zz"][done] - 1.0) < 0.05)
    assert np.all(res["porosity"] < res["initial_porosity"])


@pytest.mark.slow
def test_two_processes_with_jax_distributed_equal_one(tmp_path):
    """``cdjax sweep`` split over two processes (jax.distributed on loopback, gloo CPU
    collectives) writes a combined file equal to a one-process sweep."""
    import socket
    import subprocess
    import sys

    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    base = [sys.executable, "-m", "cdjax.cli", "sweep", str(cfg), "--cpu-devices", "1"]
    dist = ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    procs = [
        subprocess.Popen(
            [*base, "--out", str(tmp_path / "two.h5"), *dist, "--process-id", str(p)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for p in (0, 1)
    ]
    one = subprocess.run(
        [*base, "--out", str(tmp_path / "one.h5")], capture_output=True, text=True, check=False
    )
    outs = [p.communicate(timeout=900)[0] for p in procs]
    assert all(p.returncode in (0, 3) for p in procs), outs
    assert one.returncode in (0, 3), one.stdout + one.stderr
    with h5py.File(tmp_path / "two.h5") as a, h5py.File(tmp_path / "one.h5") as b:
        assert list(a.attrs["parts"]) == ["two.part0of2.h5", "two.part1of2.h5"]
        for name in ("porosity", "sigma_zz_plus", "steps", "blocked"):
            np.testing.assert_allclose(a[name][:], b[name][:], atol=1e-12, err_msg=name)
        assert (a["steps"][:] > 0).all()


@pytest.mark.slow  # ~100 s on a 2-core CI machine: run with -m slow
def test_parts_without_coordinator_merge_to_the_one_program_result(tmp_path, capsys):
    """Parts run one after another without a coordinator (``--num-processes 2
    --process-id p``), then ``cdjax merge``: the combined file equals one in-process sweep
    of all scenes; parts given out of order or missing are refused."""
    from cdjax import cli

    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    out = tmp_path / "split.h5"
    for p in (0, 1):
        args = ["sweep", str(cfg), "--out", str(out), "--num-processes", "2", "--process-id", str(p)]
        assert cli.main(args) == 0
    assert not out.exists()  # nothing combined until merged
    assert cli.main(["merge", str(out), "--num-processes", "3"]) == 2  # parts of 3: missing
    assert "missing part files" in capsys.readouterr().err
    assert cli.main(["merge", str(out), "--num-processes", "2"]) == 0

    config, _ = tiny()
    models, states, initial = sweep.build_sweep(config)
    states, progress = sweep.run(config, models, states, sweep.new_progress(config))
    one = sweep.results(config, models, states, progress, initial)
    with h5py.File(out) as f:
        assert list(f.attrs["parts"]) == ["split.part0of2.h5", "split.part1of2.h5"]
        walls = list(f.attrs["parts_wall_time_s"])
        assert f.attrs["wall_time_s"] == pytest.approx(sum(walls))
        assert f.attrs["status"] == "finished"
        for name in ("porosity", "sigma_zz_plus", "steps", "blocked", "initial_porosity"):
            np.testing.assert_allclose(f[name][:], one[name], atol=1e-10, err_msg=name)
    # a part file loads for a resume (its series are named by global scene number)
    progress1 = study.resume(tmp_path / "split.part1of2.h5", study.Kind.SWEEP).progress
    assert progress1.indices == [1, 3] and progress1.finished
    assert progress1.scenes[1].steps == int(one["steps"].ravel()[3])
    # a part alone reports the seeds it holds (here: part p = the deposit seed p)
    from cdjax import report

    part = report.load(tmp_path / "split.part1of2.h5")
    assert part.fields["porosity"].shape == (2, 1, 1)
    np.testing.assert_allclose(part.fields["porosity"][..., 0], one["porosity"][..., 1], atol=1e-10)
    # the parts together report every seed, in seed order, before any merge
    both = report.load(tmp_path / "split.part1of2.h5", tmp_path / "split.part0of2.h5")
    np.testing.assert_allclose(both.fields["porosity"], one["porosity"], atol=1e-10)
    assert both.attrs["wall_time_s"] == pytest.approx(sum(walls))
    with pytest.raises(ValueError, match="same seed twice"):
        report.load(tmp_path / "split.part1of2.h5", out)
    merged = report.load(out)  # (its attrs hold arrays: the part names and wall times)
    np.testing.assert_allclose(merged.fields["porosity"], one["porosity"], atol=1e-10)
    assert merged.attrs["parts"] == ["split.part0of2.h5", "split.part1of2.h5"]
    parts = [tmp_path / "split.part1of2.h5", tmp_path / "split.part0of2.h5"]
    with pytest.raises(InputError, match="not part 0 of 2"):
        sweep.merge_files(tmp_path / "bad.h5", parts)
    # results-only copies of the parts (archived without checkpoints) merge the same
    slim = tmp_path / "slim"
    slim.mkdir()
    for p in (0, 1):
        name = f"split.part{p}of2.h5"
        assert cli.main(["slim", str(tmp_path / name), "--out", str(slim / name)]) == 0
    with pytest.raises(InputError, match="cannot be resumed"):
        study.resume(slim / "split.part0of2.h5", study.Kind.SWEEP)
    again = tmp_path / "again.h5"
    for p in (0, 1):
        (slim / f"split.part{p}of2.h5").rename(slim / f"again.part{p}of2.h5")
    assert cli.main(["merge", str(again), "--num-processes", "2", "--parts-dir", str(slim)]) == 0
    with h5py.File(again) as a, h5py.File(out) as b:
        for name in ("porosity", "sigma_zz_plus", "steps", "blocked"):
            np.testing.assert_array_equal(a[name][:], b[name][:], err_msg=name)


def test_mixed_scenes_checkpoint_resumes_bitwise(tmp_path):
    """Scenes that differ in law, load protocol and time step run as one batch
    (:func:`cdjax.study.batch_of`); a run stopped after its first chunk and resumed
    from its batch file continues bitwise like the uninterrupted run."""
    from cdjax import io, study

    base, _ = tiny(**{"rest.max_time": "30.0", "output.chunk": "50"})
    configs = [
        sweep.scene_config(base, {"mu_t": 0.0, "mu_n": 0.0}, 3),
        sweep.scene_config(base, {"mu_t": 1.0, "mu_n": 0.0, "ramp_time": 20.0}, 4),
        sweep.scene_config(base, {"mu_t": 0.0, "mu_n": 0.0, "dt": 0.05}, 4),
    ]
    positions = [compaction.deposit(c) for c in configs]
    labels = ["a", "b", "c"]
    whole = study.batch_of(labels, configs, positions, tmp_path / "whole.h5")
    assert whole.models.rows.rolling and not whole.models.rows.torsion  # the union of the scenes' rows
    study.advance(whole)
    path = tmp_path / "batch.h5"
    cut = study.batch_of(labels, configs, positions, path)
    study.advance(cut, stop=lambda: True)
    assert not cut.finished
    stored_labels, _ = io.read_batch(path)
    assert stored_labels == labels
    resumed = study.batch_of(labels, configs, positions, path)
    assert [p.steps for p in resumed.progress.scenes] == [50, 50, 50]
    study.advance(resumed)
    assert (
        [p.steps for p in resumed.progress.scenes]
        == [p.steps for p in whole.progress.scenes]
        == [300, 300, 600]
    )
    for name in ("position", "piston_height"):
        np.testing.assert_array_equal(
            np.asarray(getattr(resumed.states, name)), np.asarray(getattr(whole.states, name)), err_msg=name
        )
    with pytest.raises(InputError, match="other scenes"):
        study.batch_of(["x", "y", "z"], configs, positions, path)
    with pytest.raises(io.FileFormatError, match="batch"):
        compaction.read_config(path)
