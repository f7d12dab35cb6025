"""The solver's levers measured side by side: ns per contact slot and Jacobi iteration.

    python experiments/bench_levers.py [--steps 3000] [--rounds 15] [--baseline f6a6c59]

On the paper's scene at (μ_t, μ_n) = (0, 0) compacted ``--steps`` steps from its deposit
(configs/fig5.toml's solver), one core, every variant of one iteration timed
interleaved with the others (``--rounds`` rounds, medians; per iteration from K = 41
minus K = 1, so the step's fixed work drops out):

* ``layout``: the iteration of the ``--baseline`` commit (impulses as (C, 2) arrays, the
  frame as (C, 3), two reductions per Nesterov iteration) against today's
  (:class:`cdjax.solver.Components`, one reduction) — the same arithmetic, results equal
  to round-off (the largest difference of the end-of-step velocities is reported);
* ``acceleration``: plain projected Jacobi against Nesterov;
* ``rows``: the rows a (0, 0) scene needs (normal, sliding) against all of them, as a
  batch of the Fig. 5 grid carries (its union of rows);
* ``dtype``: float64 against float32.

Writes experiments/results/speed_vs_error/levers.json.  Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
from benchlib import machine, write_json

from cdjax import compaction, simulate, solver, sweep
from cdjax import config as cfgmod
from cdjax.model import with_solver
from cdjax.params import Rows
from cdjax.timestep import prepare

ROOT = Path(__file__).resolve().parents[1]


def baseline_solver(commit: str):
    """``cdjax/solver.py`` as of ``commit``, imported as a module of its own."""
    text = subprocess.run(
        ["git", "show", f"{commit}:cdjax/solver.py"], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout
    path = Path(tempfile.mkdtemp()) / "solver_baseline.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("solver_baseline", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["solver_baseline"] = module  # (dataclasses look their module up)
    spec.loader.exec_module(module)
    return module


class FlatModel:
    """A model as the baseline solver reads it: its solver options as attributes of the
    model itself (``model.iterations``), as before ``cdjax.params.SolverOptions``."""

    def __init__(self, model) -> None:
        self._model = model

    def __getattr__(self, name: str):
        if hasattr(self._model.solver, name):
            return getattr(self._model.solver, name)
        return getattr(self._model.law if name.startswith("wall_") else self._model, name)


def as_module(module, prep):
    """The prepared problem and warm start as ``module``'s own classes."""
    q = prep.problem
    fields = {f.name: getattr(q, f.name) for f in dataclasses.fields(q)}
    blocks = module.LocalBlocks(**{f.name: getattr(q.blocks, f.name) for f in dataclasses.fields(q.blocks)})
    w = prep.warm
    warm = module.Impulses(normal=w.normal, sliding=w.sliding, torsion=w.torsion, rolling=w.rolling)
    return module.Problem(**{**fields, "blocks": blocks}), warm


def scene(steps: int, full_rows: bool, dtype: str):
    config, _ = cfgmod.load(sweep.SweepConfig, ROOT / "configs" / "fig5.toml", [f'solver.dtype="{dtype}"'])
    single = sweep.scene_config(config, {"mu_t": 0.0, "mu_n": 0.0}, 0)
    model, state = compaction.build(single, rows=Rows() if full_rows else None)
    state, _ = simulate.advance(model, state, steps)
    return model, state


def timed(fns: dict, arg, rounds: int) -> dict:
    for f in fns.values():
        jax.block_until_ready(f(arg))
    out = {k: [] for k in fns}
    for _ in range(rounds):
        for k, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(arg))
            out[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--baseline", default="f6a6c59")
    parser.add_argument(
        "--out", default=str(ROOT / "experiments" / "results" / "speed_vs_error" / "levers.json")
    )
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    old = baseline_solver(args.baseline)
    rows = []
    for dtype in ("float64", "float32"):
        for full in (False, True):
            model, state = scene(args.steps, full, dtype)
            prep = jax.jit(prepare)(model, state)
            slots = state.contacts.capacity
            fns, ends = {}, {}
            for acc in ("none", "nesterov"):
                for impl in ("baseline", "components"):
                    for k in (1, 41):
                        m = with_solver(model, iterations=k, acceleration=acc)
                        if impl == "baseline":
                            fn = jax.jit(lambda pr, m=m: old.solve(FlatModel(m), *as_module(old, pr))[1])
                        else:
                            fn = jax.jit(lambda pr, m=m: solver.solve(m, pr.problem, pr.warm)[1])
                        fns[(acc, impl, k)] = fn
                        if k == 41:
                            ends[(acc, impl)] = np.asarray(fn(prep))
            t = timed(fns, prep, args.rounds)
            for acc in ("none", "nesterov"):
                for impl in ("baseline", "components"):
                    ns = (t[(acc, impl, 41)] - t[(acc, impl, 1)]) / 40 / slots * 1e9
                    rows.append(
                        {
                            "dtype": dtype,
                            "rows": "all" if full else "normal+sliding",
                            "acceleration": acc,
                            "layout": impl,
                            "contact_slots": slots,
                            "ns_per_slot_iteration": ns,
                            "max_velocity_difference": float(
                                np.max(np.abs(ends[(acc, impl)] - ends[(acc, "components")]))
                            ),
                        }
                    )
                    print(rows[-1], flush=True)
    result = {
        "machine": machine(),
        "jax_version": jax.__version__,
        "state": f"paper scene (0, 0), seed 0, {args.steps} steps into compaction, configs/fig5.toml solver",
        "timing": f"one core, interleaved, median of {args.rounds} rounds, (t(K=41) - t(K=1)) / 40 / slots",
        "baseline_commit": args.baseline,
        "rows": rows,
    }
    write_json(Path(args.out), result, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
