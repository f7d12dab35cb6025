"""cdjax beside a peer engine on the same deposit: wall time to rest and porosity.

    pip install mujoco          # an optional extra of the benchmark, not of cdjax
    python experiments/bench_peers.py [--config configs/paper.toml] [--n 1015]
                                      [--mujoco-dt 0.01] [--max-time 3000] [--out ...]

The peer is MuJoCo's C engine (soft contacts, CG solver, ``condim = 6``: sliding,
torsion and rolling friction, no cohesion).  Both compact the same ballistic deposit
(``--config``'s scene, seed, capture radius) under the same piston (mass, load, start
gap), μ = 0.3 and μ_t = μ_n = 0, one core each, one after the other:

* ``cdjax_cohesive``: the config as it is (the paper's model, for the cost only);
* ``cdjax_noncohesive``: the same with F_coh = 0 (the load unchanged), the law MuJoCo
  has;
* ``mujoco_noncohesive``: MuJoCo, time step ``--mujoco-dt`` τ.  MuJoCo has no periodic
  boundaries, so the box is closed by four frictionless walls one radius outside the
  deposit's periodic cell; its porosity is measured in the walled box (x, y from −1 to
  L + 1) and carries a wall effect that cdjax's periodic cell has not.

Rest, the same rule for both: the piston's mean height over the last half of a window
of 100 τ differs from the first half's by less than 1e-5 R/τ · W (cdjax's piston-drift
condition; cdjax's own criterion also asks force balance and resting contacts), checked
every τ for MuJoCo; cut at ``--max-time``.  Writes experiments/results/bench_peers.json
with each run's wall time, simulated time, steps, porosity and the ratios to cdjax.
Yade (``apt-get install yade``) is not included: its scripts run under Yade's own
interpreter; a ``yade`` entry would be its CohFrictMat compaction of the same deposit.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import benchlib
import numpy as np

from cdjax import compaction, measure
from cdjax import config as cfgmod

ROOT = Path(__file__).resolve().parents[1]
WINDOW = 100.0  # τ
DRIFT = 1e-5  # R/τ


def cdjax_run(config: compaction.CompactionConfig) -> dict:
    model, state = compaction.build(config)
    t0 = time.perf_counter()
    state, progress = compaction.run(config, model, state, compaction.Progress())
    wall = time.perf_counter() - t0
    return {
        "wall_s": wall,
        "sim_time": float(state.time),
        "steps": progress.steps,
        "blocked": progress.blocked,
        "porosity": float(measure.porosity(model, state)),
        "dt": config.solver.dt,
        "note": "includes compilation",
    }


def mujoco_xml(x: np.ndarray, config: compaction.CompactionConfig, dt: float) -> str:
    lx, ly = config.scene.box
    top = float(np.max(x[:, 2])) + 1.0 + config.piston.start_gap
    thick = 0.5
    bodies = "\n".join(
        f'<body pos="{p[0]:.6f} {p[1]:.6f} {p[2]:.6f}"><freejoint/>'
        f'<geom type="sphere" size="1" density="1"/></body>'
        for p in x
    )
    walls = "\n".join(
        # priority: a contact takes the friction of its higher-priority geom (else the larger)
        f'<geom type="plane" size="{sx} {sy} 0.1" pos="{px} {py} {top / 2}" zaxis="{zx} {zy} 0" '
        'friction="0 0 0" priority="1"/>'
        for sx, sy, px, py, zx, zy in (
            (top, ly, -1.0, ly / 2, 1, 0),
            (top, ly, lx + 1.0, ly / 2, -1, 0),
            (lx, top, lx / 2, -1.0, 0, 1),
            (lx, top, lx / 2, ly + 1.0, 0, -1),
        )
    )
    mu = config.law.mu
    return f"""<mujoco>
  <option timestep="{dt}" gravity="0 0 0" cone="elliptic" solver="CG" iterations="50"/>
  <default><geom condim="6" friction="{mu} 0 0"/></default>
  <worldbody>
    <geom type="plane" size="{lx} {ly} 0.1" pos="{lx / 2} {ly / 2} 0"/>
    {walls}
    <body name="piston" pos="{lx / 2} {ly / 2} {top + thick}">
      <joint name="lift" type="slide" axis="0 0 1"/>
      <geom type="box" size="{lx / 2 + 0.9} {ly / 2 + 0.9} {thick}" mass="{config.piston_mass}"/>
    </body>
    {bodies}
  </worldbody>
</mujoco>"""


def mujoco_run(x: np.ndarray, config: compaction.CompactionConfig, dt: float, max_time: float) -> dict:
    import mujoco

    model = mujoco.MjModel.from_xml_string(mujoco_xml(x, config, dt))
    data = mujoco.MjData(model)
    lift = model.joint("lift").dofadr[0]
    data.qfrc_applied[lift] = -config.load
    base = float(data.qpos[model.joint("lift").qposadr[0]])
    z0 = model.body("piston").pos[2] - 0.5  # the piston's lower face at qpos = 0
    per_tau = round(1.0 / dt)
    heights: list[float] = []
    t0 = time.perf_counter()
    blocked = False
    while len(heights) * 1.0 < max_time:
        mujoco.mj_step(model, data, nstep=per_tau)
        heights.append(z0 + float(data.qpos[model.joint("lift").qposadr[0]]) - base)
        w = int(WINDOW)
        if len(heights) >= w:
            half = np.asarray(heights[-w:])
            drift = abs(half[w // 2 :].mean() - half[: w // 2].mean()) / (WINDOW / 2)
            if drift < DRIFT:
                blocked = True
                break
    wall = time.perf_counter() - t0
    lx, ly = config.scene.box
    h = heights[-1]
    grains = len(x) * 4.0 / 3.0 * np.pi
    return {
        "wall_s": wall,
        "sim_time": float(len(heights)),
        "steps": len(heights) * per_tau,
        "blocked": blocked,
        "porosity_walled_box": 1.0 - grains / ((lx + 2.0) * (ly + 2.0) * h),
        "piston_height": h,
        "dt": dt,
        "mujoco_version": mujoco.__version__,
    }


def main(argv: list[str] | None = None) -> int:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument("--config", default=str(ROOT / "configs" / "paper.toml"))
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--mujoco-dt", type=float, default=0.01)
    parser.add_argument("--max-time", type=float, default=3000.0, help="cut after this simulated time [τ]")
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_peers.json"))
    args = parser.parse_args(argv)
    config, _ = cfgmod.load(compaction.CompactionConfig, args.config, args.set)
    noncohesive, _ = cfgmod.load(compaction.CompactionConfig, args.config, [*args.set, "law.f_coh=0.0"])
    x = compaction.deposit(config)
    runs = {
        "cdjax_cohesive": cdjax_run(config),
        "cdjax_noncohesive": cdjax_run(noncohesive),
    }
    print(runs, flush=True)
    try:
        runs["mujoco_noncohesive"] = mujoco_run(x, noncohesive, args.mujoco_dt, args.max_time)
    except ImportError:
        print("mujoco is not installed (pip install mujoco): its run is left out", flush=True)
    result = {
        "machine": benchlib.machine(),
        "python": platform.python_version(),
        "config": args.config,
        "set": args.set,
        "n_spheres": len(x),
        "runs": runs,
    }
    if "mujoco_noncohesive" in runs:
        result["wall_ratio_mujoco_over_cdjax_noncohesive"] = (
            runs["mujoco_noncohesive"]["wall_s"] / runs["cdjax_noncohesive"]["wall_s"]
        )
    print(json.dumps(result, indent=2))
    benchlib.write_json(Path(args.out), result, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
