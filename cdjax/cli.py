"""Command line.

* ``cdjax compact CONFIG [--set key=value ...] --out FILE.h5`` — one compaction run;
  ``cdjax compact --resume FILE.h5`` continues an interrupted one.
* ``cdjax render FILE.h5 --out DIR`` — pictures and extended-XYZ files of a run.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from cdjax.params import InputError


def _compact(args: argparse.Namespace) -> int:
    import signal

    import jax

    from cdjax import compaction, io
    from cdjax import config as cfgmod

    if args.resume:
        if args.config or args.set:
            raise InputError("--resume continues a run with its stored config: give no CONFIG or --set.")
        config, text, model, initial, state, progress = io.load_checkpoint(args.resume)
        out = args.out or args.resume
        print(
            f"resuming {args.resume} at step {progress.steps} (t = {progress.steps * config.solver.dt:.1f} τ)"
        )
    else:
        if not args.config or not args.out:
            raise InputError("give a CONFIG and --out FILE.h5 (or --resume FILE.h5).")
        config, text = cfgmod.load(compaction.CompactionConfig, args.config, args.set)
        out = args.out
        compaction.dtype_of(config)
        initial = compaction.deposit(config)
        model, state = compaction.build(config, initial)
        progress = compaction.Progress()
    c = config
    print(
        f"cdjax compact: N = {c.scene.n_particles}, box {c.scene.box[0]}x{c.scene.box[1]} R, "
        f"mu = {c.law.mu}, mu_t = {c.law.mu_t}, mu_n = {c.law.mu_n}, d_coh = {c.law.d_coh} R, "
        f"p = {c.piston.pressure:g} F_coh/R², dt = {c.solver.dt} τ, K = {c.solver.iterations}, "
        f"{c.solver.dtype}, initial porosity {compaction.deposit_porosity(initial, c.scene.box):.4f}, "
        f"device {jax.devices()[0].device_kind}",
        flush=True,
    )
    interrupted = {"flag": False}

    def on_sigint(signum: int, frame: object) -> None:
        if interrupted["flag"]:
            raise KeyboardInterrupt
        interrupted["flag"] = True
        print("\ninterrupt: finishing the current chunk and writing a checkpoint (Ctrl-C again to abort)")

    def checkpoint(st: object, pr: compaction.Progress) -> None:
        io.write_run(out, config, text, model, initial, st, pr)

    def show(st: object, pr: compaction.Progress, rate: float) -> None:
        h = pr.series.piston_height[-1]
        print(
            f"  t = {pr.steps * c.solver.dt:9.1f} τ  h = {h:8.3f} R  E = {pr.series.porosity[-1]:.4f}  "
            f"v_p = {pr.series.piston_velocity[-1]:+.2e}  E_kin = {pr.series.kinetic_energy[-1]:.2e}  "
            f"contacts = {pr.series.n_contacts[-1]:5d}  {rate:6.0f} steps/s",
            flush=True,
        )

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        checkpoint(state, progress)
        state, progress = compaction.run(
            config,
            model,
            state,
            progress,
            on_chunk=show,
            checkpoint=checkpoint,
            stop=lambda: interrupted["flag"],
        )
    finally:
        signal.signal(signal.SIGINT, previous)
    results = io.write_run(out, config, text, model, initial, state, progress)
    if not progress.finished:
        t_now = progress.steps * c.solver.dt
        print(f"interrupted at t = {t_now:.1f} τ; resume with: cdjax compact --resume {out}")
        return 130
    status = "blocked" if progress.blocked else "NOT BLOCKED (max_time reached; not a result)"
    print(
        f"{status}: porosity {results['porosity']:.4f}, sigma_zz/p {results['sigma_zz']:.3f} "
        f"(+ {results['sigma_zz_plus']:.3f}, - {results['sigma_zz_minus']:.3f}), coordination "
        f"{results['coordination']:.3f}, t = {progress.steps * c.solver.dt:.1f} τ, {progress.steps} steps, "
        f"wall {progress.wall_time:.1f} s -> {out}"
    )
    return 0 if progress.blocked else 3


def _render(args: argparse.Namespace) -> int:
    from cdjax.render import render

    for path in render(args.file, args.out):
        print(path)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cdjax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    compact = sub.add_parser("compact", help="ballistic deposit + piston compaction to a blocked state")
    compact.add_argument("config", nargs="?", help="TOML config, e.g. configs/paper.toml")
    compact.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key, e.g. --set law.mu_t=1.0",
    )
    compact.add_argument("--out", help="result file (HDF5)")
    compact.add_argument("--resume", metavar="FILE", help="continue the run stored in FILE")
    compact.set_defaults(func=_compact)
    rend = sub.add_parser("render", help="draw the initial and final configurations of a run")
    rend.add_argument("file", help="compaction result file (HDF5)")
    rend.add_argument("--out", required=True, help="output folder")
    rend.set_defaults(func=_render)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except InputError as err:
        print(f"cdjax: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
