"""Command line: ``cdjax demo [CONFIG]``."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np

from cdjax.params import InputError


def _demo(args: argparse.Namespace) -> int:
    import jax

    from cdjax import config as cfgmod
    from cdjax.demo import DemoConfig, random_positions

    if args.config:
        cfg, _ = cfgmod.load(DemoConfig, args.config, args.set)
    else:
        cfg = cfgmod.from_dict(DemoConfig, {})
    if cfg.run.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import cdjax

    x = random_positions(cfg.scene)
    lx, ly = cfg.scene.box
    law = cdjax.ContactLaw(**vars(cfg.law))
    piston = cdjax.Piston(height=cfg.scene.height, mass=cfg.piston.mass, load=cfg.piston.pressure * lx * ly)
    model, state = cdjax.make_scene(
        x,
        box=cfg.scene.box,
        piston=piston,
        law=law,
        dt=cfg.solver.dt,
        iterations=cfg.solver.iterations,
        dtype=getattr(jnp, cfg.run.dtype),
    )
    volume = 4.0 / 3.0 * np.pi * len(x)
    print(
        f"cdjax {cdjax.__version__} demo: {len(x)} spheres, box {lx}x{ly} R, "
        f"piston load {piston.load:.3g} F_coh, dt {cfg.solver.dt}, K {cfg.solver.iterations}, "
        f"{cfg.run.dtype}, device {jax.devices()[0].platform}"
    )
    start = time.perf_counter()
    done = 0
    while done < cfg.run.steps:
        n = min(cfg.run.report_every, cfg.run.steps - done)
        t0 = time.perf_counter()
        state, info = cdjax.advance(model, state, n)
        jax.block_until_ready(state.position)
        done += n
        rate = n / (time.perf_counter() - t0)
        h = float(state.piston_height)
        porosity = 1.0 - volume / (lx * ly * h)
        energy = float(cdjax.kinetic_energy(model, state))
        print(
            f"  t = {float(state.time):8.1f} τ  piston h = {h:7.3f} R  porosity = {porosity:.4f}  "
            f"E_kin = {energy:.3e}  contacts = {int(info.n_contacts[-1]):4d}  "
            f"residual = {float(info.residual.max[-1]):.1e}  {rate:7.1f} steps/s",
            flush=True,
        )
    wall = time.perf_counter() - start
    forces = cdjax.contact_forces(model, state)
    valid = np.asarray(forces.valid)
    mean_fn = float(np.mean(np.asarray(forces.normal_force)[valid]))
    print(
        f"done: {done} steps in {wall:.1f} s; final porosity {porosity:.4f}; "
        f"{int(valid.sum())} contacts, mean normal force {mean_fn:.3f} F_coh; "
        f"max overlap {float(np.max(info.max_overlap)):.2e} R"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cdjax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the engine's small demo scene")
    demo.add_argument("config", nargs="?", help="TOML config (default: built-in demo)")
    demo.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key, e.g. --set run.steps=500",
    )
    demo.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except InputError as err:
        print(f"cdjax: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
