"""A process's start: the persistent compilation cache (cdjax.compilation_cache) — where
it goes, that a program's own choice is kept, that a second process reads what the first
compiled — and jax-md's neighbour lists loaded without the rest of jax-md (cdjax._jaxmd)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from cdjax import compilation_cache
from cdjax.compilation_cache import default_dir

ROOT = Path(__file__).resolve().parents[1]


def test_the_default_folder_follows_the_environment():
    assert default_dir({"CDJAX_JAX_CACHE": "off"}) is None
    assert default_dir({"CDJAX_JAX_CACHE": "OFF "}) is None
    assert default_dir({"CDJAX_JAX_CACHE": "/scratch/c"}) == Path("/scratch/c")
    assert default_dir({"XDG_CACHE_HOME": "/home/u/.c"}) == Path("/home/u/.c/cdjax/jax")
    assert default_dir({}) == Path.home() / ".cache" / "cdjax" / "jax"


def test_a_folder_that_cannot_be_written_is_refused(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(OSError, match="not writable"):
        compilation_cache.enable(tmp_path / "file" / "cache")


def test_a_folder_the_program_chose_is_kept():
    """conftest chose the suite's folder before cdjax was imported: cdjax keeps it."""
    current = jax.config.jax_compilation_cache_dir
    if not current:
        pytest.skip("the suite runs without a cache (CDJAX_JAX_CACHE=off)")
    assert compilation_cache.enable_default() == Path(current)


def test_prune_removes_the_oldest_entries_beyond_the_limit(tmp_path):
    """Ten 1000-byte entries written one after another (with their access-time files):
    pruned to 4500 bytes, the six oldest go, the four newest and unrelated files stay."""
    for k in range(10):
        (tmp_path / f"k{k}-cache").write_bytes(b"x" * 1000)
        (tmp_path / f"k{k}-atime").write_bytes(b"t" * 8)
        os.utime(tmp_path / f"k{k}-cache", ns=(k * 10**9, k * 10**9))
    (tmp_path / "other").write_bytes(b"y" * 5000)
    assert compilation_cache.prune(tmp_path, 4500) == 6
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted(["other"] + [f"k{k}-{s}" for k in range(6, 10) for s in ("cache", "atime")])
    assert compilation_cache.prune(tmp_path, 4500) == 0


def test_enabling_the_cache_leaves_jaxs_per_write_size_limit_off(tmp_path):
    """JAX's size limit rescans the folder at every write (minutes per sweep with its
    thousands of small entries): cdjax prunes once instead."""
    code = "import jax, cdjax.model; print(jax.config.jax_compilation_cache_max_size)"
    assert _python(code, {"CDJAX_JAX_CACHE": str(tmp_path / "c")}) == "-1"


def _python(code: str, env: dict[str, str]) -> str:
    done = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, **env},
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return done.stdout.strip().splitlines()[-1]


def test_importing_cdjax_turns_it_on_in_the_default_folder_or_not_at_all(tmp_path):
    code = "import jax, cdjax.model; print(jax.config.jax_compilation_cache_dir)"
    assert _python(code, {"CDJAX_JAX_CACHE": str(tmp_path / "c")}) == str(tmp_path / "c")
    assert (tmp_path / "c").is_dir()
    assert _python(code, {"CDJAX_JAX_CACHE": "off"}) == "None"


@pytest.mark.slow
def test_a_second_process_reads_the_compiled_programs(tmp_path):
    """Two processes advance the same 5-sphere column: the first fills the cache folder,
    the second finds its programs there, and both end bitwise equal."""
    code = (
        "import json, numpy as np, cdjax, sys; sys.path.insert(0, 'tests'); from scenes import column\n"
        "piston = cdjax.Piston(height=10.0, mass=10.0, load=1.0)\n"
        "solver = cdjax.SolverOptions(dtype='float32')\n"
        "m, s = cdjax.make_scene(column(5), box=(10.0, 10.0), piston=piston, solver=solver)\n"
        "s, _ = cdjax.advance(m, s, 200)\n"
        "print(json.dumps(np.asarray(s.position).tolist()))"
    )
    env = {"CDJAX_JAX_CACHE": str(tmp_path / "c")}
    first = _python(code, env)
    stored = {p.name for p in (tmp_path / "c").iterdir()}
    assert stored
    second = _python(code, env)
    assert {p.name for p in (tmp_path / "c").iterdir()} == stored  # nothing compiled anew
    assert json.loads(first) == json.loads(second)


@pytest.mark.slow  # (13 s of subprocess imports; CI's slow set runs it)
def test_cdjax_loads_only_the_jax_md_it_needs_and_jax_md_still_imports_whole():
    code = (
        "import sys, cdjax.neighbors, cdjax.scene\n"
        "before = sorted(k for k in sys.modules if k.split('.')[0] == 'jax_md')\n"
        "import jax_md\n"
        "whole = hasattr(jax_md, 'energy') and jax_md.partition is cdjax.neighbors.partition\n"
        "print(before, whole)"
    )
    out = _python(code, {"CDJAX_JAX_CACHE": "off"})
    assert out == "['jax_md.dataclasses', 'jax_md.partition', 'jax_md.space', 'jax_md.util'] True"
