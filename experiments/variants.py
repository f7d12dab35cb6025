"""Why is E(0, 0) 0.66 and not the paper's 0.54?  Model variants side by side (issue 19).

    python experiments/variants.py [--stage NAME ...] [--list] [--report]

Every variant is the paper's scene (``configs/paper.toml``: N = 1015, 25R × 25R, μ = 0.3,
piston 1000 ρR³, p = F_coh/(400 R²); the solver defaults K = 20 Nesterov, dt = 0.2,
float64) with ``--set`` style overrides, run at (μ_t, μ_n) = (0,0), (1,0), (0,1), (1,1)
(some at (0,0) and (1,1) only) on the deposits of seeds 0–3 — the same deposits across
variants unless the deposit is the variable, so differences are paired seed by seed.

The variants are grouped in **stages**: a stage is one batched program (its scenes
share the static options — cohesion law, sliding threshold, iteration count), run to
every scene's blocked state (``cdjax.rest``, the criterion of ``configs/fig5.toml``).
Its checkpoint (``runs/variants/STAGE.h5``, every 5 min and on Ctrl-C) is resumed when
the script is started again; a finished stage's per-scene results are written to
``experiments/results/variants/stages/STAGE.json`` and never rerun.  ``--report`` reads
the finished stages and writes ``summary.json``, ``table.md`` and ``variants.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib
import jax
import numpy as np

from cdjax import batch, compaction, driver
from cdjax import config as cfgmod
from cdjax import study as cdjax_study
from cdjax.params import use_precision

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "configs" / "paper.toml"
OUT = ROOT / "experiments" / "results" / "variants"
RUNS = ROOT / "runs" / "variants"
SEEDS = (0, 1, 2, 3)
FOUR = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0))
TWO = ((0.0, 0.0), (1.0, 1.0))
#: The study's common settings: fig5.toml's time limit (paper.toml's is 20 000 τ).
COMMON = ("rest.max_time=6000.0",)

#: The paper's values (Fig. 5 / Table 1): E at the four points, σ⁺ and σ⁻ at (0,0) and (1,1).
PAPER = {
    "porosity": {(0.0, 0.0): 0.54, (1.0, 0.0): 0.72, (0.0, 1.0): 0.62, (1.0, 1.0): 0.82},
    "sigma_zz_plus": {(0.0, 0.0): 2.2, (1.0, 1.0): 1.1},
    "sigma_zz_minus": {(0.0, 0.0): -1.2, (1.0, 1.0): -0.1},
}


@dataclasses.dataclass(frozen=True)
class Variant:
    """A model variant: ``--set`` overrides of the base config, run at ``points``."""

    name: str
    overrides: tuple[str, ...]
    what: str
    points: tuple[tuple[float, float], ...] = FOUR


def _d(value: float) -> str:
    return f"{value:g}"


def _stages() -> dict[str, list[Variant]]:
    d_values = (0.05, 1e-2, 1e-3, 1e-4)
    stages: dict[str, list[Variant]] = {}
    stages["range"] = [
        Variant(
            "baseline" if d == 0.05 else f"range_d{_d(d)}",
            () if d == 0.05 else (f"law.d_coh={d}",),
            f"range law, d_coh = {_d(d)} R" + (" (the default)" if d == 0.05 else ""),
        )
        for d in d_values
    ]
    stages["bond"] = [
        Variant(
            f"bond_d{_d(d)}",
            ('law.cohesion="bond"', f"law.d_coh={d}"),
            f"bond law (cohesion from touch until the gap exceeds d), d_coh = {_d(d)} R",
        )
        for d in d_values
    ]
    # margin 0.3 R: a harder load drives the piston faster, dt·v must stay below the
    # margin; the margin changes the mass splitting at finite K, hence the control
    wide = "solver.margin=0.3"
    stages["load"] = [
        Variant("margin_0.3", (wide,), "control: the baseline with the load stage's margin 0.3 R"),
        Variant("pressure_x4", (wide, "piston.pressure=0.01"), "pressure × 4 (p = F_coh/(100 R²))"),
        Variant("pressure_x16", (wide, "piston.pressure=0.04"), "pressure × 16 (p = F_coh/(25 R²))"),
        Variant("capture_2R", (wide, "deposit.capture_radius=2.0"), "deposit r_capt = 2R (capture on touch)"),
        Variant("capture_2.5R", (wide, "deposit.capture_radius=2.5"), "deposit r_capt = 2.5R"),
    ]
    # the variant that moves E(0,0) most (the cohesion range) with the one that brings
    # E(1,1) to the paper's without moving E(0,0) (the deposit), over the d trend
    stages["combined"] = [
        Variant(
            f"capture_2R+range_d{_d(d)}",
            ("deposit.capture_radius=2.0", f"law.d_coh={d}"),
            f"deposit r_capt = 2R and range law d_coh = {_d(d)} R",
        )
        for d in (1e-3, 3e-4, 1e-4)
    ]
    # at (0,0) and (1,1) only: slow loading lengthens the runs (the session's budget)
    stages["protocol"] = [
        Variant("ramp_300", ("piston.ramp_time=300.0",), "load ramped 0 → F over 300 τ", TWO),
        Variant("ramp_1000", ("piston.ramp_time=1000.0",), "load ramped 0 → F over 1000 τ", TWO),
        Variant("speed_0.1", ("piston.max_speed=0.1",), "piston drive capped at 0.1 R/τ", TWO),
        Variant("speed_0.03", ("piston.max_speed=0.03",), "piston drive capped at 0.03 R/τ", TWO),
    ]
    stages["compressive"] = [
        Variant(
            "coulomb_compressive",
            ('law.sliding_threshold="compressive"',),
            "Coulomb limit μ·max(F_n, 0), without the cohesion offset (floor, piston, pairs)",
        )
    ]
    stages["soft_K5"] = [Variant("soft_K5", ("solver.iterations=5",), "soft: K = 5 iterations")]
    stages["soft_K10"] = [Variant("soft_K10", ("solver.iterations=10",), "soft: K = 10 iterations")]
    # the closest combination at a converged time step (dt = 0.2 is not, at d = 1e-4 R)
    stages["converged"] = [
        Variant(
            "capture_2R+range_d0.0001_dt0.1",
            ("deposit.capture_radius=2.0", "law.d_coh=0.0001", "solver.dt=0.1"),
            "deposit r_capt = 2R and range law d_coh = 1e-4 R at dt = 0.1 τ (converged in dt)",
        )
    ]
    # the range law's trend between the d values above
    stages["range_fine"] = [Variant("range_d0.0003", ("law.d_coh=0.0003",), "range law, d_coh = 3e-4 R")]
    # the time step at small d; margin 0.2 R since dt·v may reach 0.1 R at dt = 0.4, and
    # dt = 0.2 again at that margin (the margin changes the mass splitting at finite K)
    for law, extra in (("range", ()), ("bond", ('law.cohesion="bond"',))):
        runs = [(1e-4, dt, TWO) for dt in (0.1, 0.2, 0.4)]
        if law == "range":
            runs.append((1e-4, 0.05, ((0.0, 0.0),)))
        stages[f"dt_{law}"] = [
            Variant(
                f"{law}_d{_d(d)}_dt{dt:g}_margin0.2",
                (*extra, f"law.d_coh={d}", f"solver.dt={dt}", "solver.margin=0.2"),
                f"{law} law, d_coh = {_d(d)} R, dt = {dt:g} τ",
                points,
            )
            for d, dt, points in runs
        ]
    return stages


STAGES = _stages()


@dataclasses.dataclass(frozen=True)
class Study:
    """Where the study reads its base config and writes (``--base``/``--out`` for a smoke
    run on a small scene)."""

    base: Path = BASE
    out: Path = OUT
    runs: Path = RUNS
    seeds: tuple[int, ...] = SEEDS


def scene_configs(
    study: Study, variant: Variant
) -> list[tuple[str, compaction.CompactionConfig, float, float, int]]:
    """(label, config, μ_t, μ_n, seed) of every scene of ``variant``."""
    out = []
    for mu_t, mu_n in variant.points:
        for seed in study.seeds:
            sets = [*COMMON, *variant.overrides, f"law.mu_t={mu_t}", f"law.mu_n={mu_n}", f"scene.seed={seed}"]
            config, _ = cfgmod.load(compaction.CompactionConfig, study.base, sets)
            label = json.dumps(
                {"variant": variant.name, "mu_t": mu_t, "mu_n": mu_n, "seed": seed, "overrides": sets[:-3]}
            )
            out.append((label, config, mu_t, mu_n, seed))
    return out


def run_stage(study: Study, name: str) -> None:
    """Run stage ``name`` to the end (resuming its checkpoint) and write its results;
    a stage whose results exist for the same variants and seeds is skipped."""
    done = study.out / "stages" / f"{name}.json"
    if done.exists():
        stored = json.loads(done.read_text())
        wanted = json.loads(json.dumps([dataclasses.asdict(v) for v in STAGES[name]]))
        if stored["variants"] != wanted or stored["seeds"] != list(study.seeds):
            raise SystemExit(f"{done} holds other variants or seeds than stage {name!r}: move it away.")
        print(f"[{name}] finished before: {done}")
        return
    scenes = [s for v in STAGES[name] for s in scene_configs(study, v)]
    labels = [s[0] for s in scenes]
    configs = [s[1] for s in scenes]
    cache: dict[tuple, np.ndarray] = {}

    def deposit(c: compaction.CompactionConfig) -> np.ndarray:
        key = (c.scene, c.deposit)
        if key not in cache:
            cache[key] = compaction.deposit(c)
        return cache[key]

    positions = [deposit(c) for c in configs]
    ckpt = study.runs / f"{name}.h5"
    study.runs.mkdir(parents=True, exist_ok=True)
    run = cdjax_study.batch_of(labels, configs, positions, ckpt)
    if run.progress.n_finished or any(p.steps for p in run.progress.scenes):
        print(f"[{name}] resumed {ckpt}: {run.progress.n_finished}/{len(labels)} finished")
    t0 = time.time()

    def on_chunk(st: object, pr: driver.RunProgress, rate: float) -> None:
        slow = max(range(len(pr.scenes)), key=lambda k: (not pr.scenes[k].finished, pr.scenes[k].steps))
        print(
            f"[{name}] {time.time() - t0:7.0f} s  {pr.n_finished}/{len(pr.scenes)} finished "
            f"({pr.n_blocked} blocked)  {rate:7.0f} scene-steps/s  longest: "
            f"{json.loads(labels[slow])} at {pr.scenes[slow].steps} steps",
            flush=True,
        )

    cdjax_study.advance(run, on_chunk=on_chunk)
    models, states, progress = run.models, run.states, run.progress
    if not progress.finished:
        print(f"[{name}] interrupted: checkpoint {ckpt}")
        raise SystemExit(130)
    rows = []
    for k, (label, config, *_rest) in enumerate(scenes):
        p = progress.scenes[k]
        m = compaction.measurements(batch.take(models, k), batch.take(states, k), config.piston.pressure, p)
        rows.append(
            {
                **json.loads(label),
                **{key: m[key] for key in ("porosity", "sigma_zz", "sigma_zz_plus", "sigma_zz_minus")},
                "coordination": m["coordination"],
                "blocked": p.blocked,
                "steps": p.steps,
                "max_overlap": float(np.max(p.series.max_overlap, initial=0.0)),
                "max_piston_speed": float(np.max(np.abs(p.series.piston_velocity), initial=0.0)),
                "max_residual": float(np.max(p.series.residual_max, initial=0.0)),
                "sim_time": m["sim_time"],
                "deposit_porosity": compaction.deposit_porosity(positions[k], config.scene.box),
            }
        )
    variants = [dataclasses.asdict(v) for v in STAGES[name]]
    benchlib.write_json(
        done,
        {
            "stage": name,
            "variants": variants,
            "base": str(study.base.relative_to(ROOT)),
            "seeds": list(study.seeds),
            "common": list(COMMON),
            "machine": benchlib.machine(),
            "jax": jax.__version__,
            "devices": len(jax.devices()),
            "wall_s": progress.wall_time,
            "scenes": rows,
        },
    )
    ckpt.unlink(missing_ok=True)
    print(f"[{name}] done in {progress.wall_time:.0f} s: {done}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", nargs="*", help="stages to run (default: all, in order)")
    ap.add_argument("--list", action="store_true", help="list the stages and their variants")
    ap.add_argument("--report", action="store_true", help="summarise the finished stages")
    ap.add_argument("--base", type=Path, default=BASE, help="base config (default configs/paper.toml)")
    ap.add_argument("--seeds", type=int, default=len(SEEDS), help="deposit seeds 0 … n−1")
    ap.add_argument("--out", type=Path, default=OUT, help="results folder")
    ap.add_argument("--runs", type=Path, default=RUNS, help="checkpoint folder")
    args = ap.parse_args()
    study = Study(args.base.resolve(), args.out.resolve(), args.runs.resolve(), tuple(range(args.seeds)))
    if args.list:
        for name, variants in STAGES.items():
            n = sum(len(v.points) * len(study.seeds) for v in variants)
            print(f"{name} ({n} scenes): " + ", ".join(v.name for v in variants))
        return
    if args.report:
        import variants_report

        variants_report.main(study.out)
        return
    use_precision("float64")
    for name in args.stage or list(STAGES):
        if name not in STAGES:
            raise SystemExit(f"unknown stage {name!r}: choose from {list(STAGES)}")
        run_stage(study, name)


if __name__ == "__main__":
    main()
