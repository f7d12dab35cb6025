"""Evidence for the blocked-state criterion (cdjax.rest): does every run stop soon after
its porosity froze, and does nothing move afterwards?

    cdjax sweep configs/fig5.toml --set sweep.seeds=1 --out runs/rest/fig5_seed0.h5   # idle machine
    python experiments/rest_study.py [--only STAGE ...]

Stages (each saved to experiments/results/rest/summary.json when done; run files under
runs/rest/, resumed where they stopped):

* ``runs``: ``configs/quick.toml``, and ``configs/paper.toml`` at (0, 0) and (1, 1), to
  the blocked state; then each continued for ``AFTER_RUN`` τ without the criterion.
* ``sweep``: reads the 36-point seed-0 sweep made by the command above (its wall time is
  the CLI's): every scene's freeze and stop.
* ``cut``: the two scenes of the committed 4-seed sweep that ran to its 6000 τ cut in
  other seeds, (0.5, 0, seed 1) and (0, 0, seed 3), to the blocked state as a batch (the
  third, (1, 0, seed 0), is in the seed-0 sweep).
* ``figure``: ``stop_vs_freeze.png``, stop − freeze per scene against the former
  criterion's (the committed seed-0 sweep, ``experiments/results/fig5/parts/``).
* ``continuation``: the six (μ_t, 0) scenes and four more of the seed-0 sweep, and the two
  ``cut`` scenes, continued together for ``AFTER`` τ from their stop, without the
  criterion.

Definitions.  The *freeze* is the first series sample after which the porosity stays
within 1e-4 of its value at the stop.  A continuation's *moves* are |ΔE| and |Δh| between
the mean over the stop's window (the last W = 100 τ before the stop) and the mean over
the continuation's last 100 τ (means, because a packing made springy by a finite K lets
the heavy piston ring by up to ±4e-3 R around a fixed height for hundreds of τ); the
largest instantaneous |Δh| is reported beside them.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import benchlib  # (first: XLA CPU devices)
import jax
import numpy as np
from figures import save_figure

from cdjax import batch, buffers, compaction, driver, io, study, sweep
from cdjax import config as cfgmod
from cdjax.measure import porosity_of_height
from cdjax.params import use_precision
from cdjax.statistics import mean_sem

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "rest"
RUNS = ROOT / "runs" / "rest"
SWEEP = RUNS / "fig5_seed0.h5"
SUMMARY = OUT / "summary.json"
AFTER = 3000.0  # τ of continuation of the sweep's scenes
AFTER_RUN = 1000.0  # τ of continuation of the single runs
TOL_E = 1e-4
#: name → (config, overrides)
RUN_CASES = {
    "quick": ("quick.toml", []),
    "paper00": ("paper.toml", []),
    "paper11": ("paper.toml", ["law.mu_t=1.0", "law.mu_n=1.0"]),
}
#: the committed 4-seed sweep's scenes cut at 6000 τ (experiments/results/fig5/parts)
CUT = ((0.5, 0.0, 1), (0.0, 0.0, 3))
#: scenes of the seed-0 sweep continued besides the six (μ_t, 0) ones
MORE = ((0.0, 0.3), (0.0, 1.0), (0.3, 0.3), (1.0, 1.0))


def freeze_time(series: dict[str, np.ndarray], e_stop: float) -> float:
    """First sample time after which |E − e_stop| < TOL_E for good (τ)."""
    far = np.flatnonzero(np.abs(series["porosity"] - e_stop) >= TOL_E)
    return float(series["time"][far[-1] + 1]) if len(far) else float(series["time"][0])


def window_mean_height(series: dict[str, np.ndarray], t_end: float, window: float) -> float:
    sel = (series["time"] > t_end - window + 1e-9) & (series["time"] <= t_end + 1e-9)
    return float(np.mean(series["piston_height"][sel]))


def continue_batch(models, states, n_steps: int, chunk: int = 500):
    """Advance a stacked batch by ``n_steps`` without any criterion; per scene the
    per-step piston heights (printing progress)."""
    heights, done = [], 0
    t0 = time.perf_counter()
    while done < n_steps:
        n = min(chunk, n_steps - done)
        states, infos = batch.advance(models, states, np.full(batch.batch_size(states), n), chunk=chunk)
        heights.append(np.stack([np.asarray(i.piston_height) for i in infos]))
        done += n
        print(f"  continuation {done}/{n_steps} steps, wall {time.perf_counter() - t0:.0f} s", flush=True)
    return states, np.concatenate(heights, axis=1), time.perf_counter() - t0


def moves(model, series, t_stop: float, window: float, heights: np.ndarray) -> dict[str, float]:
    """|ΔE| and |Δh| of a continuation (module docstring)."""
    dt = float(model.solver.dt)
    h_stop = window_mean_height(series, t_stop, window)
    last = heights[-round(window / dt) :]
    h_end = float(np.mean(last))
    e = lambda h: float(porosity_of_height(model, h))  # noqa: E731
    return {
        "dE": e(h_end) - e(h_stop),
        "dh": h_end - h_stop,
        "max_abs_dh_instantaneous": float(np.max(np.abs(heights - series["piston_height"][-1]))),
    }


def stage_runs(summary: dict) -> None:
    RUNS.mkdir(parents=True, exist_ok=True)
    for name, (cfg, overrides) in RUN_CASES.items():
        if name in summary.get("runs", {}):
            continue
        config, text = cfgmod.load(compaction.CompactionConfig, ROOT / "configs" / cfg, overrides)
        use_precision(config.solver.dtype)
        # a run not in the summary did not finish: start it again
        run = study.new_compaction(config, text, RUNS / f"{name}.h5", overwrite=True)
        t0 = time.perf_counter()
        res = study.advance(
            run,
            on_chunk=lambda s, p, r, name=name: print(
                f"[{name}] t = {p.scenes[0].series.time[-1]:.0f} τ E = {p.scenes[0].series.porosity[-1]:.5f}",
                flush=True,
            ),
        )
        wall = time.perf_counter() - t0
        model, state = study.scene(run)
        progress = run.progress.scenes[0]
        series = progress.series.arrays()
        t_stop = progress.steps * float(model.solver.dt)
        freeze = freeze_time(series, res["porosity"])
        stacked = batch.stack([model])
        after = round(AFTER_RUN / float(model.solver.dt))
        _, heights, _ = continue_batch(stacked, batch.stack([state]), after)
        summary.setdefault("runs", {})[name] = {
            "config": cfg,
            "overrides": overrides,
            "blocked": progress.blocked,
            "porosity": res["porosity"],
            "sigma_zz": res["sigma_zz"],
            "sigma_zz_plus": res["sigma_zz_plus"],
            "freeze_t": freeze,
            "stop_t": t_stop,
            "stop_minus_freeze_t": t_stop - freeze,
            "wall_s": wall,
            "verdict": progress.verdict.summary(config.rest),
            f"after_{AFTER_RUN:.0f}": moves(model, series, t_stop, config.rest.window, heights[0]),
        }
        save(summary)


def scene_record(config, p, label, e_stop: float) -> dict:
    series = p.series.arrays()
    t_stop = p.steps * config.solver.dt
    freeze = freeze_time(series, e_stop)
    return {
        "mu_t": label.values["mu_t"],
        "mu_n": label.values["mu_n"],
        "seed": label.seed,
        "blocked": p.blocked,
        "porosity": e_stop,
        "freeze_t": freeze,
        "stop_t": t_stop,
        "stop_minus_freeze_t": t_stop - freeze,
        "verdict": p.verdict.summary(config.rest),
        "n_moving_spheres": p.verdict.n_moving_spheres,
        "moving_energy": p.verdict.moving_energy,
    }


def stage_sweep(summary: dict) -> None:
    if not SWEEP.exists():
        raise SystemExit(f"{SWEEP} missing: run the sweep first (module docstring).")
    stored = study.resume(SWEEP, study.Kind.SWEEP)
    config, models, progress = stored.config, stored.models, stored.progress
    if not progress.finished:
        raise SystemExit(f"{SWEEP} is not finished: cdjax sweep --resume {SWEEP}")
    labels = sweep.points(config)
    scenes = []
    for k, p in enumerate(progress.scenes):
        e_stop = float(porosity_of_height(batch.take(models, k), p.series.piston_height[-1]))
        scenes.append(scene_record(config, p, labels[progress.indices[k]], e_stop))
    gaps = [s["stop_minus_freeze_t"] for s in scenes]
    summary["sweep"] = {
        "file": str(SWEEP.relative_to(ROOT)),
        "command": "cdjax sweep configs/fig5.toml --set sweep.seeds=1 --out runs/rest/fig5_seed0.h5",
        "wall_s": progress.wall_time,
        "all_blocked": all(s["blocked"] for s in scenes),
        "max_stop_minus_freeze_t": max(gaps),
        "median_stop_minus_freeze_t": float(np.median(gaps)),
        "simulated_t": float(sum(s["stop_t"] for s in scenes)),
        "frozen_t": float(sum(s["freeze_t"] for s in scenes)),
        "scenes": scenes,
    }
    save(summary)


def stage_cut(summary: dict) -> None:
    """The formerly cut scenes, as a batch with the grid's rows (like the sweep)."""
    sweep_config, _ = sweep.read_config(SWEEP)
    rows = sweep.rows_of(sweep_config)
    configs = [sweep.scene_config(sweep_config, {"mu_t": t, "mu_n": n}, s) for t, n, s in CUT]
    stacked, states = sweep.build_scenes(configs, [compaction.deposit(c) for c in configs], rows)
    progress = driver.scenes_of([driver.Progress() for _ in CUT])
    t0 = time.perf_counter()
    states, progress = sweep.run(
        sweep_config,
        stacked,
        states,
        progress,
        on_chunk=lambda s, pr, r: print(f"[cut] {pr.n_blocked}/{len(pr.scenes)} blocked", flush=True),
    )
    records = []
    for k, (p, label) in enumerate(zip(progress.scenes, CUT, strict=True)):
        e_stop = float(porosity_of_height(batch.take(stacked, k), p.series.piston_height[-1]))
        records.append(scene_record(sweep_config, p, label, e_stop))
    summary["cut"] = {"wall_s": time.perf_counter() - t0, "scenes": records}
    save(summary)
    _CACHE["cut"] = (stacked, states, progress)


_CACHE: dict[str, tuple] = {}


def stage_continuation(summary: dict) -> None:
    stored = study.resume(SWEEP, study.Kind.SWEEP)
    config, models, states, progress = stored.config, stored.models, stored.states, stored.progress
    labels = sweep.points(config)
    wanted = [(t, 0.0) for t in config.sweep.mu_t] + list(MORE)
    picks = [
        k
        for k, b in enumerate(progress.indices)
        if (labels[b].values["mu_t"], labels[b].values["mu_n"]) in wanted
    ]
    if "cut" not in _CACHE:
        stage_cut(summary)
    cut_models, cut_states, cut_progress = _CACHE["cut"]
    all_models = [batch.take(models, k) for k in picks] + batch.unstack(cut_models)
    all_states = [batch.take(states, k) for k in picks] + batch.unstack(cut_states)
    series = [progress.scenes[k].series.arrays() for k in picks] + [
        p.series.arrays() for p in cut_progress.scenes
    ]
    names = [
        (labels[b].values["mu_t"], labels[b].values["mu_n"], labels[b].seed)
        for b in (progress.indices[k] for k in picks)
    ] + list(CUT)
    stops = [progress.scenes[k].steps * config.solver.dt for k in picks] + [
        p.steps * config.solver.dt for p in cut_progress.scenes
    ]
    shared = buffers.share(all_models, all_states)
    stacked = batch.stack(all_models)
    n_steps = round(AFTER / config.solver.dt)
    print(f"continuing {len(names)} scenes by {AFTER:.0f} τ", flush=True)
    _, heights, wall = continue_batch(stacked, batch.stack(shared), n_steps)
    records = []
    for k, name in enumerate(names):
        m = moves(all_models[k], series[k], stops[k], config.rest.window, heights[k])
        records.append({"mu_t": name[0], "mu_n": name[1], "seed": name[2], "stop_t": stops[k], **m})
    summary["continuation"] = {
        "after_t": AFTER,
        "wall_s": wall,
        "n_continued": len(records),
        "max_abs_dE": max(abs(r["dE"]) for r in records),
        "max_abs_dh": max(abs(r["dh"]) for r in records),
        "scenes": records,
    }
    save(summary)


#: the committed seed-0 sweep under the former criterion (velocity and energy thresholds)
FORMER = ROOT / "experiments" / "results" / "fig5" / "parts" / "fig5.part0of4.h5"


def stage_figure(summary: dict) -> None:
    """stop − freeze per scene, former criterion (the committed seed-0 sweep) against this
    one; and the seed-0 sweep's porosity traces near their stops."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    new = {(s["mu_t"], s["mu_n"]): s for s in summary["sweep"]["scenes"]}
    former, former_e = {}, {}
    for g in io.read_sweep_series(FORMER, ("time", "porosity")).scenes.values():
        former[(float(g.attrs["mu_t"]), float(g.attrs["mu_n"]))] = (g.arrays["time"], g.arrays["porosity"])
    grid = io.read_sweep_results(FORMER, ("mu_t", "mu_n", "porosity")).arrays
    for a, x in enumerate(grid["mu_t"]):
        for b, y in enumerate(grid["mu_n"]):
            former_e[(float(x), float(y))] = float(grid["porosity"][a, b, 0])
    diff = [new[k]["porosity"] - former_e[k] for k in new]
    mean, sem = mean_sem(diff)
    summary["sweep"]["porosity_minus_former"] = {
        "mean": mean,
        "sem": sem,
        "max_abs": float(np.max(np.abs(diff))),
    }
    keys = sorted(new, key=lambda k: new[k]["stop_t"])
    old_gap = []
    for k in keys:
        t, e = former[k]
        old_gap.append(t[-1] - freeze_time({"time": t, "porosity": e}, float(e[-1])))
    summary["sweep"]["former_stop_minus_freeze_t"] = dict(
        zip([f"{a},{b}" for a, b in keys], map(float, old_gap), strict=True)
    )
    window = summary["meta"]["rest"]["window"]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    x = np.arange(len(keys))
    ax[0].semilogy(x, np.maximum(old_gap, 1), "s", mfc="none", label="former criterion (committed sweep)")
    ax[0].semilogy(x, [max(new[k]["stop_minus_freeze_t"], 1) for k in keys], "o", label="cdjax.rest")
    ax[0].axhline(window + 50, color="k", lw=0.8, ls="--", label="W + 50 τ")
    ax[0].set_xticks(x, [f"{a:g},{b:g}" for a, b in keys], rotation=90, fontsize=6)
    ax[0].set_xlabel("(μ_t, μ_n), seed 0, by stop time")
    ax[0].set_ylabel("stop − porosity freeze [τ]")
    ax[0].legend(fontsize=7)
    for g in io.read_sweep_series(SWEEP, ("time", "porosity")).scenes.values():
        t, e = g.arrays["time"], g.arrays["porosity"]
        ax[1].plot(t - t[-1], e - e[-1], lw=0.6)
    ax[1].axhspan(-TOL_E, TOL_E, color="0.85")
    ax[1].set_xlim(-300, 0)
    ax[1].set_ylim(-1e-3, 5e-3)
    ax[1].set_xlabel("t − stop [τ]")
    ax[1].set_ylabel("E − E(stop)")
    ax[1].set_title("36 scenes of the seed-0 sweep; grey: ±1e-4", fontsize=9)
    save_figure(fig, OUT / "stop_vs_freeze.png", dpi=130)
    save(summary)


def save(summary: dict) -> None:
    s = summary
    flat = {
        "quick_freeze_t": s.get("runs", {}).get("quick", {}).get("freeze_t"),
        "quick_stop_t": s.get("runs", {}).get("quick", {}).get("stop_t"),
        "sweep_wall_s": s.get("sweep", {}).get("wall_s"),
        "sweep_all_blocked": s.get("sweep", {}).get("all_blocked"),
        "sweep_max_stop_minus_freeze_t": s.get("sweep", {}).get("max_stop_minus_freeze_t"),
        "continuation_max_abs_dE": s.get("continuation", {}).get("max_abs_dE"),
        "continuation_max_abs_dh": s.get("continuation", {}).get("max_abs_dh"),
        "n_continued": s.get("continuation", {}).get("n_continued"),
    }
    s.update(flat)
    s["meta"] = {
        "machine": benchlib.machine(),
        "jax_version": jax.__version__,
        "devices": len(jax.devices()),
        "rest": dataclasses.asdict(compaction.CompactionConfig().rest),
        "tolerance_E": TOL_E,
    }
    benchlib.write_json(SUMMARY, s)


def main() -> None:
    stages = {
        "runs": stage_runs,
        "sweep": stage_sweep,
        "cut": stage_cut,
        "continuation": stage_continuation,
        "figure": stage_figure,
    }
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=list(stages), default=list(stages))
    args = ap.parse_args()
    summary = benchlib.read_json(SUMMARY, {})
    for name in args.only:
        if name == "cut" and "continuation" in args.only:
            continue  # the continuation runs it (it needs its states)
        print(f"== {name}", flush=True)
        stages[name](summary)
    print({k: v for k, v in summary.items() if not isinstance(v, dict)})


if __name__ == "__main__":
    main()
