"""Bad inputs of every CLI command end in one line ``cdjax: error: …`` and exit status 2.

No simulation runs here: each bad input is refused before anything compiles.  Files "of
the wrong kind" are tiny HDF5 files with the ``format`` attribute of another kind (or
none), or plain text files.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from cdjax.cli import DEVICE_FLAG, main

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
QUICK = str(CONFIGS / "quick.toml")
FIT = str(CONFIGS / "fit-small.toml")
SWEEP = str(CONFIGS / "fig5-quick.toml")


@pytest.fixture(autouse=True)
def _one_cpu_device(monkeypatch):
    """``cdjax sweep`` sets XLA_FLAGS for one CPU device per core unless the flag is set:
    set it (to what the rest of the suite gets by default) and restore it afterwards."""
    flags = os.environ.get("XLA_FLAGS", "")
    if DEVICE_FLAG not in flags:
        monkeypatch.setenv("XLA_FLAGS", f"{flags} {DEVICE_FLAG}=1".strip())


def fails(capsys, argv: list[str], *names: str) -> str:
    """Run ``cdjax ARGV``: status 2, one line ``cdjax: error: …`` on stderr naming ``names``."""
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("cdjax: error: "), err
    assert "Traceback" not in err
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    return lines[0]


def h5(path: Path, fmt: str | None, **datasets: object) -> Path:
    """A tiny HDF5 file with attribute ``format`` = ``fmt`` (none if None) and ``datasets``
    (``a/b`` names groups)."""
    with h5py.File(path, "w") as f:
        if fmt is not None:
            f.attrs["format"] = fmt
        f.attrs["config"] = "[scene]\nseed = 0\n"
        for name, data in datasets.items():
            f.create_dataset(name.replace("__", "/"), data=data)
    return path


def text(path: Path, content: str = "not a cdjax file\n") -> Path:
    path.write_text(content)
    return path


def fake_sweep(path: Path) -> Path:
    """A sweep file with results only (enough for report, slim, merge's checks)."""
    grid = np.zeros((1, 1, 2))
    return h5(
        path,
        "cdjax.sweep",
        mu_t=np.zeros(1),
        mu_n=np.zeros(1),
        porosity=grid + 0.5,
        steps=grid + 10,
        checkpoint__indices=np.arange(2),
    )


# --- compact --------------------------------------------------------------------------


def test_compact_missing_config(capsys, tmp_path):
    line = fails(capsys, ["compact", "configs/nonexist.toml", "--out", tmp_path / "x.h5"], "nonexist.toml")
    assert "no such config file" in line


def test_compact_invalid_toml(capsys, tmp_path):
    bad = text(tmp_path / "bad.toml", "[scene\nn_particles = 10\n")
    assert "invalid TOML" in fails(capsys, ["compact", bad, "--out", tmp_path / "x.h5"], bad)


def test_compact_unknown_key(capsys, tmp_path):
    bad = text(tmp_path / "bad.toml", "[sceen]\nn_particles = 10\n")
    fails(capsys, ["compact", bad, "--out", tmp_path / "x.h5"], "'sceen'", bad)


def test_compact_bad_value_and_bad_set(capsys, tmp_path):
    out = tmp_path / "x.h5"
    fails(
        capsys, ["compact", QUICK, "--set", "solver.dt=-1", "--out", out], "solver.dt", "--set solver.dt=-1"
    )
    fails(capsys, ["compact", QUICK, "--set", "solver.dt", "--out", out], "--set expects key=value")
    fails(capsys, ["compact", QUICK, "--set", "solver.dtypo=1", "--out", out], "solver.dtypo")


def test_compact_config_that_is_not_text(capsys, tmp_path):
    binary = h5(tmp_path / "run.h5", "cdjax.compaction")
    fails(capsys, ["compact", binary, "--out", tmp_path / "x.h5"], binary, "not a TOML config file")


def test_compact_missing_arguments(capsys, tmp_path):
    fails(capsys, ["compact", QUICK], "--out")
    run = h5(tmp_path / "run.h5", "cdjax.compaction")
    fails(capsys, ["compact", QUICK, "--resume", run], "--resume continues")


def test_compact_output_folder_missing(capsys, tmp_path):
    out = tmp_path / "no" / "such" / "x.h5"
    fails(capsys, ["compact", QUICK, "--out", out], out, "does not exist")
    fails(capsys, ["compact", QUICK, "--out", tmp_path], tmp_path, "is a folder")
    assert not out.parent.exists()


def test_compact_resume_missing_file(capsys, tmp_path):
    fails(capsys, ["compact", "--resume", tmp_path / "gone.h5"], "gone.h5", "does not exist")


def test_compact_resume_not_hdf5(capsys, tmp_path):
    notes = text(tmp_path / "notes.h5")
    line = fails(capsys, ["compact", "--resume", notes], notes, "not an HDF5 file")
    assert "compaction" in line


def test_compact_resume_of_another_kind(capsys, tmp_path):
    for fmt, kind in (("cdjax.sweep", "sweep"), ("cdjax.fit", "fit")):
        other = h5(tmp_path / f"{kind}.h5", fmt)
        line = fails(capsys, ["compact", "--resume", other], other)
        assert f"is a cdjax {kind} file, not a compaction file" in line
        assert "`cdjax compact --resume` reads compaction files (written by `cdjax compact`)" in line


def test_compact_resume_of_a_foreign_or_incomplete_file(capsys, tmp_path):
    foreign = h5(tmp_path / "foreign.h5", None)
    fails(capsys, ["compact", "--resume", foreign], foreign, "not a cdjax file")
    newer = h5(tmp_path / "newer.h5", "cdjax.compaction.v9")
    fails(capsys, ["compact", "--resume", newer], newer, "'cdjax.compaction.v9'")
    cut = h5(tmp_path / "cut.h5", "cdjax.compaction")
    fails(capsys, ["compact", "--resume", cut], cut, "not a complete cdjax compaction file")


# --- sweep ----------------------------------------------------------------------------


def test_sweep_missing_config_and_arguments(capsys, tmp_path):
    fails(capsys, ["sweep", tmp_path / "nonexist.toml", "--out", tmp_path / "s.h5"], "nonexist.toml")
    fails(capsys, ["sweep", SWEEP], "--out")
    fails(capsys, ["sweep", SWEEP, "--out", tmp_path / "s.h5", "--coordinator", "h:1"], "--coordinator")


def test_sweep_unknown_key_and_process_id(capsys, tmp_path):
    bad = text(tmp_path / "bad.toml", "[sweep]\nmu_x = [0.0]\n")
    fails(capsys, ["sweep", bad, "--out", tmp_path / "s.h5"], "sweep.mu_x", bad)
    args = ["sweep", SWEEP, "--out", tmp_path / "s.h5", "--num-processes", "2", "--process-id", "3"]
    fails(capsys, args, "process id 3")
    fails(capsys, ["sweep", SWEEP, "--out", tmp_path / "no" / "s.h5"], "does not exist")


def test_sweep_resume_of_wrong_files(capsys, tmp_path):
    run = h5(tmp_path / "run.h5", "cdjax.compaction")
    line = fails(capsys, ["sweep", "--resume", run], run)
    assert "is a cdjax compaction file, not a sweep file" in line and "`cdjax sweep --resume`" in line
    fails(capsys, ["sweep", "--resume", text(tmp_path / "notes.h5")], "notes.h5", "not an HDF5 file")
    fails(capsys, ["sweep", "--resume", tmp_path / "gone.h5"], "gone.h5", "does not exist")
    fails(capsys, ["sweep", "--resume", run, "--set", "law.mu=1"], "--resume continues")
    slim = fake_sweep(tmp_path / "slim.h5")
    with h5py.File(slim, "a") as f:
        f.attrs["results_only"] = True
    fails(capsys, ["sweep", "--resume", slim], slim, "results-only")


# --- merge ----------------------------------------------------------------------------


def test_merge_missing_parts_and_count(capsys, tmp_path):
    fails(capsys, ["merge", tmp_path / "s.h5", "--num-processes", "2"], "missing part files", "s.part0of2.h5")
    fails(capsys, ["merge", tmp_path / "s.h5", "--num-processes", "1"], "--num-processes 1")


def test_merge_parts_of_the_wrong_kind(capsys, tmp_path):
    h5(tmp_path / "s.part0of2.h5", "cdjax.compaction")
    text(tmp_path / "s.part1of2.h5")
    line = fails(capsys, ["merge", tmp_path / "s.h5", "--num-processes", "2"], "s.part0of2.h5")
    assert "is a cdjax compaction file, not a sweep file: `cdjax merge` reads sweep files" in line
    text(tmp_path / "s.part0of2.h5")
    fails(capsys, ["merge", tmp_path / "s.h5", "--num-processes", "2"], "s.part0of2.h5", "not an HDF5 file")
    fake_sweep(tmp_path / "s.part0of2.h5")  # results only, not every result array
    fails(capsys, ["merge", tmp_path / "s.h5", "--num-processes", "2"], "s.part0of2.h5", "not a complete")
    assert not (tmp_path / "s.h5").exists()


# --- slim -----------------------------------------------------------------------------


def test_slim_bad_source(capsys, tmp_path):
    out = tmp_path / "copy.h5"
    fails(capsys, ["slim", tmp_path / "gone.h5", "--out", out], "gone.h5", "does not exist")
    fails(capsys, ["slim", text(tmp_path / "notes.h5"), "--out", out], "notes.h5", "not an HDF5 file")
    run = h5(tmp_path / "run.h5", "cdjax.compaction")
    line = fails(capsys, ["slim", run, "--out", out], run)
    assert "is a cdjax compaction file, not a sweep file: `cdjax slim` reads sweep files" in line
    assert not out.exists() and not (tmp_path / "copy.h5.tmp").exists()


def test_slim_bad_output(capsys, tmp_path):
    src = fake_sweep(tmp_path / "s.h5")
    fails(capsys, ["slim", src, "--out", tmp_path / "no" / "copy.h5"], "copy.h5", "does not exist")


# --- fit ------------------------------------------------------------------------------


def test_fit_bad_free_name(capsys, tmp_path):
    args = ["fit", FIT, "--target-porosity", "0.6", "--out", tmp_path / "f.h5"]
    fails(capsys, [*args, "--free", "mu_q"], "mu_q")
    fails(capsys, [*args, "--free", "mu_t", "--free", "mu_t"], "distinct names")


def test_fit_bad_targets(capsys, tmp_path):
    args = ["fit", FIT, "--free", "mu_t", "--out", tmp_path / "f.h5"]
    fails(capsys, [*args, "--target-porosity", "1.5"], "target porosity", "1.5")
    fails(capsys, [*args, "--target-porosity", "0.6", "--target-sigma-plus", "-1"], "σ⁺_zz")


def test_fit_bad_config_and_output(capsys, tmp_path):
    args = ["--target-porosity", "0.6", "--free", "mu_t"]
    fails(capsys, ["fit", tmp_path / "nonexist.toml", *args, "--out", tmp_path / "f.h5"], "nonexist.toml")
    fails(
        capsys, ["fit", FIT, *args, "--set", "fit.optimizer='sgd'", "--out", tmp_path / "f.h5"], "optimizer"
    )
    fails(capsys, ["fit", FIT, *args, "--out", tmp_path / "no" / "f.h5"], "f.h5", "does not exist")


# --- no finished result lost -----------------------------------------------------------


class _StartedError(Exception):
    """Raised by a stand-in for a run's constructor: the command got past its checks."""


def result_file(path: Path, fmt: str, status: str) -> Path:
    h5(path, fmt)
    with h5py.File(path, "a") as f:
        f.attrs["status"] = status
    return path


def refused_and_kept(capsys, argv: list, path: Path, *names: str) -> None:
    """The command refuses with one line naming ``names``; ``path`` is byte for byte kept."""
    before = path.read_bytes()
    fails(capsys, argv, path, "--overwrite", *names)
    assert path.read_bytes() == before
    assert not path.with_name(path.name + ".tmp").exists()


@pytest.fixture
def no_runs(monkeypatch):
    """A command that passes its checks raises _StartedError instead of running."""
    from cdjax import study

    def start(*args, **kwargs):
        raise _StartedError(kwargs)

    monkeypatch.setattr(study, "new_compaction", start)
    monkeypatch.setattr(study, "new_sweep", start)
    return start


def test_compact_keeps_an_existing_result(capsys, tmp_path, no_runs):
    out = result_file(tmp_path / "quick.h5", "cdjax.compaction", "blocked")
    refused_and_kept(capsys, ["compact", QUICK, "--out", out], out, "a finished compaction (blocked)")
    unfinished = result_file(tmp_path / "half.h5", "cdjax.compaction", "interrupted")
    refused_and_kept(
        capsys, ["compact", QUICK, "--out", unfinished], unfinished, f"cdjax compact --resume {unfinished}"
    )
    notes = text(tmp_path / "notes.h5")
    refused_and_kept(capsys, ["compact", QUICK, "--out", notes], notes, "not a cdjax result")
    # a resumed run written elsewhere keeps what is there too
    refused_and_kept(capsys, ["compact", "--resume", unfinished, "--out", out], out, "finished")
    with pytest.raises(_StartedError) as started:
        main(["compact", QUICK, "--out", str(out), "--overwrite"])
    assert started.value.args[0] == {"overwrite": True}


def test_sweep_keeps_an_existing_result(capsys, tmp_path, no_runs):
    out = result_file(tmp_path / "s.h5", "cdjax.sweep/2", "finished")
    refused_and_kept(capsys, ["sweep", SWEEP, "--out", out], out, "a finished sweep (finished)")
    part = result_file(tmp_path / "s.part1of2.h5", "cdjax.sweep/2", "running")
    argv = ["sweep", SWEEP, "--out", out, "--num-processes", "2", "--process-id", "1"]
    refused_and_kept(capsys, argv, part, f"cdjax sweep --resume {out} --num-processes 2 --process-id 1")
    with pytest.raises(_StartedError):
        main([str(a) for a in [*argv, "--overwrite"]])


def test_fit_merge_and_slim_keep_an_existing_result(capsys, tmp_path):
    out = result_file(tmp_path / "f.h5", "cdjax.fit", "converged")
    args = ["fit", FIT, "--target-porosity", "0.6", "--free", "mu_t", "--out", out]
    refused_and_kept(capsys, args, out, "a finished fit (converged)")
    combined = result_file(tmp_path / "s.h5", "cdjax.sweep/2", "finished")
    fake_sweep(tmp_path / "s.part0of2.h5")
    fake_sweep(tmp_path / "s.part1of2.h5")
    refused_and_kept(capsys, ["merge", combined, "--num-processes", "2"], combined, "finished sweep")
    refused_and_kept(capsys, ["slim", tmp_path / "s.part0of2.h5", "--out", combined], combined, "sweep")


def test_study_keeps_an_existing_result(tmp_path):
    from cdjax import compaction, study
    from cdjax import config as cfgmod
    from cdjax.errors import InputError

    config, config_text = cfgmod.load(compaction.CompactionConfig, QUICK, [])
    out = result_file(tmp_path / "run.h5", "cdjax.compaction", "interrupted")
    with pytest.raises(InputError, match=r"unfinished compaction .*study.resume.*overwrite=True"):
        study.new_compaction(config, config_text, out)


# --- report ---------------------------------------------------------------------------


def test_report_of_a_compaction_file(capsys, tmp_path):
    run = h5(tmp_path / "x.h5", "cdjax.compaction")
    line = fails(capsys, ["report", run, "--out", tmp_path / "rep"])
    assert line == (
        f"cdjax: error: {run} is a cdjax compaction file, not a sweep file: "
        "`cdjax report` reads sweep files (written by `cdjax sweep`)."
    )
    assert not (tmp_path / "rep").exists()


def test_report_bad_files(capsys, tmp_path):
    out = ["--out", tmp_path / "rep"]
    fails(capsys, ["report", tmp_path / "gone.h5", *out], "gone.h5", "does not exist")
    fails(capsys, ["report", text(tmp_path / "notes.h5"), *out], "notes.h5", "not an HDF5 file")
    fails(capsys, ["report", h5(tmp_path / "fit.h5", "cdjax.fit"), *out], "fit.h5", "a cdjax fit file")
    fails(capsys, ["report", h5(tmp_path / "cut.h5", "cdjax.sweep"), *out], "cut.h5", "not a complete")
    one = fake_sweep(tmp_path / "s.h5")
    fails(capsys, ["report", one, one, *out], "same seed twice")
    fails(capsys, ["report", one, "--out", text(tmp_path / "notes.txt")], "notes.txt")  # --out is a file


# --- render ---------------------------------------------------------------------------


def test_render_of_a_sweep_file(capsys, tmp_path):
    sweep = fake_sweep(tmp_path / "s.h5")
    line = fails(capsys, ["render", sweep, "--out", tmp_path / "pics"], sweep)
    assert "is a cdjax sweep file, not a compaction file: `cdjax render` reads compaction files" in line


def test_render_of_a_non_file(capsys, tmp_path):
    out = ["--out", tmp_path / "pics"]
    fails(capsys, ["render", tmp_path / "gone.h5", *out], "gone.h5", "does not exist")
    fails(capsys, ["render", tmp_path, *out], "is a folder")
    fails(capsys, ["render", text(tmp_path / "notes.h5"), *out], "notes.h5", "not an HDF5 file")


# --- the one error type ---------------------------------------------------------------


def test_file_errors_are_input_errors():
    import cdjax
    from cdjax import errors, params

    assert issubclass(errors.FileFormatError, errors.InputError)
    assert issubclass(errors.InputError, ValueError)
    assert params.InputError is errors.InputError is cdjax.InputError
    assert cdjax.FileFormatError is errors.FileFormatError


def test_python_m_cdjax_is_the_command_line(tmp_path):
    """`python -m cdjax` runs the same command line as the console script (its exit status
    and error)."""
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "cdjax",
            "fit",
            str(tmp_path / "missing.toml"),
            "--free",
            "mu_t",
            "--target-porosity",
            "0.8",
            "--out",
            str(tmp_path / "o.h5"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert done.returncode == 2, done.stderr
    assert "missing.toml" in done.stderr and "cdjax: error:" in done.stderr
