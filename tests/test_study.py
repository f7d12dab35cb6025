"""The file-backed run (cdjax.study): a signal stops a run cleanly at the end of its chunk
with a whole file, and the resumed run ends bitwise where the uninterrupted one does."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest

from cdjax import config as cfgmod
from cdjax import io, study
from cdjax.compaction import CompactionConfig

SMALL = {
    "scene": {"n_particles": 20, "box": [6.0, 6.0], "seed": 1},
    "solver": {"dtype": "float64", "iterations": 20},
    "rest": {"max_time": 20.0},
    "output": {"chunk": 50, "series_every": 10},
}


def _config() -> CompactionConfig:
    return cfgmod.from_dict(CompactionConfig, {k: dict(v) for k, v in SMALL.items()})


def test_interruptible_turns_signals_into_a_flag_and_restores_the_handlers() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with study.interruptible() as stopped:
        assert not stopped()
        os.kill(os.getpid(), signal.SIGTERM)  # would end the process outside
        assert stopped()
        with pytest.raises(KeyboardInterrupt):  # a second Ctrl-C aborts
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.slow  # (a subprocess run; CI's slow set runs it)
def test_a_signal_stops_a_run_that_resumes_bitwise(tmp_path: Path) -> None:
    config = _config()
    text = cfgmod.dumps(config)
    whole = study.new_compaction(config, text, tmp_path / "whole.h5")
    study.advance(whole)
    assert whole.finished and whole.progress.scenes[0].steps == 200  # max_time 20 τ at dt 0.1

    cut = study.new_compaction(config, text, tmp_path / "cut.h5")
    chunks = {"n": 0}

    def term_after_two(states: object, progress: object, rate: float) -> None:
        chunks["n"] += 1
        if chunks["n"] == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    study.advance(cut, on_chunk=term_after_two)
    assert not cut.finished and cut.progress.scenes[0].steps == 100
    assert io.read_status(cut.path, "compaction") == "interrupted"

    resumed = study.resume(cut.path, study.Kind.COMPACTION)
    assert resumed.config == config and resumed.progress.scenes[0].steps == 100
    results = study.advance(resumed)
    assert resumed.finished and resumed.progress.scenes[0].steps == 200
    for name in ("position", "velocity", "angular_velocity", "piston_height"):
        a, b = (np.asarray(getattr(r.states, name)) for r in (resumed, whole))
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert results["porosity"] == io.read_run(whole.path).results["porosity"]
