"""Shared pieces of the benchmark scripts: one XLA CPU device per core, machine
description, timing, scenes, the step profile.

Import this module before anything imports jax-md (which starts JAX's backend): it sets
``XLA_FLAGS`` so that the batch can be sharded over every core.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

from cdjax import hostdevices

if hostdevices.DEVICE_FLAG not in os.environ.get("XLA_FLAGS", ""):
    hostdevices.use_cpu_devices()

import jax
import jax.numpy as jnp
import numpy as np

from cdjax import compaction, simulate, sweep
from cdjax._pytree import replace
from cdjax.contacts import detect
from cdjax.model import with_solver
from cdjax.solver import body_velocities, project
from cdjax.timestep import prepare, step


def read_json(path: Path, default: object = None) -> object:
    """The JSON document at ``path``, or ``default`` if there is none."""
    return json.loads(path.read_text()) if path.exists() else default


def write_json(path: Path, data: object, indent: int = 1) -> None:
    """Write ``data`` as JSON to ``path`` atomically (``path.tmp``, then renamed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=indent) + "\n")
    tmp.replace(path)


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def scenes(config: sweep.SweepConfig, size: int):
    """Models and states of the first ``size`` scenes of the (repeated) batch order."""
    pts = sweep.points(config)
    deposits = sweep.deposits(config)
    rows = sweep.rows_of(config)
    out = []
    for b in range(size):
        point = pts[b % len(pts)]
        single = sweep.scene_config(config, point.values, point.seed)
        model, state = compaction.build(single, deposits[point.seed], rows=rows)
        out.append((model, state))
    return out


def timed_jit(fn, *args, repeats: int = 5) -> float:
    """Median seconds of jitted ``fn(*args)`` (compiled and run once before timing)."""
    jitted = jax.jit(fn)
    jax.block_until_ready(jitted(*args))
    return median_time(lambda: jax.block_until_ready(jitted(*args)), max(repeats, 5))


def iteration_cost(model, state, repeats: int = 5, low: int = 1, high: int | None = None) -> dict:
    """One step of ``model`` at ``state`` at its K, and one Jacobi iteration's seconds,
    (t_high − t_low)/(high − low) from steps at K = ``high`` (default: the model's) and
    ``low``, also in ns per contact slot."""
    K = model.solver.iterations
    high = K if high is None else high

    def at(k: int) -> float:
        return timed_jit(
            lambda m, s: step(with_solver(m, iterations=k), s)[0].position, model, state, repeats=repeats
        )

    t_step = at(K)
    t_high = t_step if high == K else at(high)
    per_iter = (t_high - at(low)) / (high - low)
    return {
        "scene_step_s": t_step,
        "K": K,
        "iterations_compared": [low, high],
        "contact_slots": state.contacts.capacity,
        "jacobi_iteration_s": per_iter,
        "ns_per_slot_iteration": per_iter / state.contacts.capacity * 1e9,
    }


def profile_step(config, repeats: int) -> dict:
    """Split one step of the paper scene (after 300 steps of compaction) into its parts."""
    (model, state), *_ = scenes(config, 1)
    state, _ = simulate.advance(model, state, 300)
    K = model.solver.iterations

    def timed(fn, *args) -> float:
        return timed_jit(fn, *args, repeats=repeats)

    cost = iteration_cost(model, state, repeats)
    t_step, per_iter = cost["scene_step_s"], cost["jacobi_iteration_s"]
    nbrs = state.neighbors
    t_nbr = timed(lambda s: s.neighbors.update(s.position).idx, state)
    t_detect = timed(
        lambda m, s: detect(m, s.position, s.piston_height, nbrs, s.contacts.capacity)[0].normal, model, state
    )
    prep = jax.jit(prepare)(model, state)
    problem, warm = prep.problem, prep.warm

    # Each loop carries what the other half would produce, perturbed by a negligible
    # data dependence, so that XLA cannot hoist the timed half out of the loop.
    def scatter_loop(pr, p):
        def body(_, q):
            v = body_velocities(pr, q)
            return replace(q, normal=q.normal * (1.0 + 1e-30 * jnp.sum(v)))

        return jax.lax.fori_loop(0, K, body, p).normal

    def gather_loop(pr, p):
        def body(_, v6):
            q = project(model, pr, p, v6, model.solver.relaxation)
            return v6 * (1.0 + 1e-30 * jnp.sum(q.normal))

        return jax.lax.fori_loop(0, K, body, body_velocities(pr, p))

    t_scatter = timed(scatter_loop, problem, warm)
    t_gather = timed(gather_loop, problem, warm)
    overhead = t_step - K * per_iter
    n_contacts = int(np.sum(np.asarray(state.contacts.valid)))
    return {
        "scene_step_s": t_step,
        "K": K,
        "contact_slots": state.contacts.capacity,
        "contacts_in_use": n_contacts,
        "jacobi_iteration_s": per_iter,
        "jacobi_share": K * per_iter / t_step,
        "overhead_s": overhead,
        "overhead_share": overhead / t_step,
        "neighbor_update_s": t_nbr,
        "detect_and_frames_s": t_detect,
        "scatter_s": t_scatter / K,
        "gather_project_s": t_gather / K,
        "scatter_share_of_iteration": t_scatter / K / per_iter,
        "gather_project_share_of_iteration": t_gather / K / per_iter,
        "ns_per_contact_update_single": per_iter / state.contacts.capacity * 1e9,
    }


def run_sweep(name: str, config, text: str, path: Path, what: str = "") -> None:
    """Run (or resume) the checkpointed sweep of ``config`` in run file ``path`` to its
    end over every device, printing progress per chunk (``what``: the scenes, for the
    first line); exits (status 1, the file kept) if it was interrupted: rerun to resume."""
    import sys

    from cdjax import batch, study

    path.parent.mkdir(parents=True, exist_ok=True)
    resumed = path.exists()
    run = study.resume(path, study.Kind.SWEEP) if resumed else study.new_sweep(config, text, path)
    print(f"{name}: {config.n_scenes} scenes{what}{' (resumed)' if resumed else ''}", flush=True)
    t0 = time.perf_counter()

    def on_chunk(states, progress, rate: float) -> None:
        steps = [p.steps for p in progress.scenes]
        print(
            f"  {name}: {progress.n_finished}/{len(steps)} finished, steps {min(steps)}..{max(steps)}, "
            f"{rate:.0f} scene-steps/s, {time.perf_counter() - t0:.0f} s",
            flush=True,
        )

    study.advance(run, mesh=batch.scene_mesh(jax.devices()), on_chunk=on_chunk)
    if not run.finished:
        sys.exit(f"{name} interrupted: rerun to resume from {path}")
