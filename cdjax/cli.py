"""Command line.

* ``cdjax compact CONFIG [--set key=value ...] --out FILE.h5`` — one compaction run;
  ``cdjax compact --resume FILE.h5`` continues an interrupted one.
* ``cdjax sweep CONFIG [--set key=value ...] --out FILE.h5`` — a batched sweep over a
  grid of law and load parameters (Fig. 5: μ_t × μ_n); ``cdjax sweep --resume FILE.h5`` continues one.
* ``cdjax report FILE.h5 [PART.h5 ...] --out DIR`` — every grid point, Fig. 5, Table 1,
  additivity, interactions and summary of a sweep.
* ``cdjax render FILE.h5 --out DIR`` — pictures and extended-XYZ files of a run.

A bad input (a missing or invalid config, an unknown key, a file of the wrong kind, an
unwritable output path) ends in one line ``cdjax: error: …`` and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from cdjax.errors import InputError
from cdjax.hostdevices import DEVICE_FLAG, join_processes, use_cpu_devices
from cdjax.params import use_precision

if TYPE_CHECKING:  # the commands import JAX's modules lazily (XLA_FLAGS, jax.distributed)
    from cdjax import study
    from cdjax.driver import RunProgress
    from cdjax.model import State
    from cdjax.sweep import SweepConfig, SweepProgress


def _refuse_existing(path: str, overwrite: bool, resume: str | None = None) -> None:
    """One line, and nothing written, if a command would replace the file at ``path``
    without ``--overwrite``; an unfinished run is pointed at ``resume`` (its command)."""
    from cdjax import io

    found = io.existing(path)
    if found is None or overwrite:
        return
    how = f"continue it with `{resume}`, or " if resume and found.unfinished else ""
    raise InputError(f"{path} holds {found}: {how}give --overwrite to replace it, or write elsewhere.")


def _compact(args: argparse.Namespace) -> int:
    import jax

    from cdjax import compaction, io, study
    from cdjax import config as cfgmod

    if args.resume:
        if args.config or args.set:
            raise InputError("--resume continues a run with its stored config: give no CONFIG or --set.")
        stored = compaction.read_config(args.resume, "`cdjax compact --resume`")[0]
        use_precision(stored.solver.dtype, stored.n_particles)
        io.check_writable(args.out or args.resume)
        if args.out and Path(args.out).resolve() != Path(args.resume).resolve():
            _refuse_existing(args.out, args.overwrite)
        run = study.resume(args.resume, study.Kind.COMPACTION)
        run.path = Path(args.out or args.resume)
        steps = run.progress.scenes[0].steps
        print(f"resuming {args.resume} at step {steps} (t = {steps * run.config.solver.dt:.1f} τ)")
    else:
        if not args.config or not args.out:
            raise InputError("give a CONFIG and --out FILE.h5 (or --resume FILE.h5).")
        config, text = cfgmod.load(compaction.CompactionConfig, args.config, args.set)
        io.check_writable(args.out)
        _refuse_existing(args.out, args.overwrite, f"cdjax compact --resume {args.out}")
        use_precision(config.solver.dtype, config.n_particles)
        run = study.new_compaction(config, text, args.out, overwrite=True)
    c = run.config
    print(
        f"cdjax compact: N = {c.n_particles}, box {c.scene.box[0]}x{c.scene.box[1]} R, "
        f"mu = {c.law.mu}, mu_t = {c.law.mu_t}, mu_n = {c.law.mu_n}, d_coh = {c.law.d_coh} R, "
        f"p = {c.piston.pressure:g} F_coh/R², dt = {c.solver.dt} τ, K = {c.solver.iterations}, "
        f"{c.solver.dtype}, initial porosity {compaction.deposit_porosity(run.initial[0], c.scene.box):.4f}, "
        f"device {jax.devices()[0].device_kind}",
        flush=True,
    )

    def show(st: State, runs: RunProgress, rate: float) -> None:
        pr = runs.scenes[0]
        s = pr.series
        print(
            f"  t = {s.time[-1]:9.1f} τ  h = {s.piston_height[-1]:8.3f} R  E = {s.porosity[-1]:.4f}  "
            f"v_p = {s.piston_velocity[-1]:+.2e}  E_kin = {s.kinetic_energy[-1]:.2e}  "
            f"contacts = {s.n_contacts[-1]:5d}  {rate:6.0f} steps/s  {_rest_state(pr, c.rest)}",
            flush=True,
        )

    results = study.advance(run, on_chunk=show)
    progress = run.progress.scenes[0]
    if not progress.finished:
        t_now = progress.steps * float(c.solver.dt)
        print(f"interrupted at t = {t_now:.1f} τ; resume with: cdjax compact --resume {run.path}")
        return 130
    status = "blocked" if progress.blocked else "NOT BLOCKED (max_time reached; not a result)"
    if progress.verdict is not None:
        print(f"rest criterion at t = {progress.verdict.time:.1f} τ: {progress.verdict.summary(c.rest)}")
    print(
        f"{status}: porosity {results['porosity']:.4f}, sigma_zz/p {results['sigma_zz']:.3f} "
        f"(compressive {results['sigma_zz_plus']:+.3f}, tensile {results['sigma_zz_minus']:+.3f}), "
        f"coordination "
        f"{results['coordination']:.3f}, t = {results['sim_time']:.1f} τ, {progress.steps} steps, "
        f"wall {progress.wall_time:.1f} s -> {run.path}"
    )
    return 0 if progress.blocked else 3


def _rest_state(progress: object, rest: object) -> str:
    """The rest criterion's last verdict, short: what still fails."""
    v = getattr(progress, "verdict", None)
    if v is None:
        return ""
    return "blocked" if v.blocked else "; ".join(v.failed(rest))


CPU_DEVICES_HELP = (
    f"CPU devices for the batch (default: one per core; ignored if XLA_FLAGS has {DEVICE_FLAG})"
)


def _sweep_resume_command(combined: str, n_proc: int, proc: int) -> str:
    """The command that continues this process's part of a sweep."""
    part = f" --num-processes {n_proc} --process-id {proc}" if n_proc > 1 else ""
    return f"cdjax sweep --resume {combined}{part}"


def _sweep_run(args: argparse.Namespace, out: str) -> study.Run:
    """The new or resumed sweep part this process runs."""
    from cdjax import config as cfgmod
    from cdjax import io, study, sweep

    if args.resume:
        if args.config or args.set:
            raise InputError("--resume continues a sweep with its stored config: give no CONFIG or --set.")
        io.check_writable(out)
        stored = sweep.read_config(out, "`cdjax sweep --resume`")[0]
        use_precision(stored.solver.dtype, stored.n_particles)
        run = study.resume(out, study.Kind.SWEEP)
        print(f"resuming {out}: {run.progress.n_finished}/{len(run.progress.scenes)} scenes finished")
        return run
    if not args.config:
        raise InputError("give a CONFIG and --out FILE.h5 (or --resume FILE.h5).")
    config, text = cfgmod.load(sweep.SweepConfig, args.config, args.set)
    use_precision(config.solver.dtype, config.n_particles)
    scenes = sweep.owned(config, args.process_id, args.num_processes)
    io.check_writable(out)
    resume = _sweep_resume_command(args.out, args.num_processes, args.process_id)
    _refuse_existing(out, args.overwrite, resume)
    return study.new_sweep(config, text, out, scenes, overwrite=True)


def _sweep_monitor(config: SweepConfig) -> Callable[[State, SweepProgress, float], None]:
    """The per-chunk progress line of a sweep: counts, rate and its slowest scene."""
    import numpy as np

    from cdjax import sweep

    labels = sweep.points(config)

    def show(st: State, pr: SweepProgress, rate: float) -> None:
        running = [b for b, p in enumerate(pr.scenes) if not p.finished]
        line = (
            f"  wall {pr.wall_time:7.0f} s  blocked {pr.n_blocked:3d}/{len(pr.scenes)}  "
            f"cut {pr.n_finished - pr.n_blocked}  {rate:6.0f} scene-steps/s"
        )
        if running:
            heights = np.array([pr.scenes[b].series.piston_height[-1] for b in running])
            slow = running[int(np.argmax(heights))]
            p = pr.scenes[slow]
            line += (
                f"  slowest ({labels[pr.indices[slow]].describe()}): t = {p.series.time[-1]:7.1f} τ "
                f"h = {p.series.piston_height[-1]:7.3f} R E = {p.series.porosity[-1]:.4f} "
                f"v_p = {p.series.piston_velocity[-1]:+.1e}  {_rest_state(p, config.rest)}"
            )
        print(line, flush=True)

    return show


def _sweep(args: argparse.Namespace) -> int:
    import jax
    import numpy as np

    n_proc, proc = args.num_processes, args.process_id
    if args.coordinator and n_proc == 1:
        raise InputError("--coordinator needs --num-processes > 1.")
    together = n_proc > 1 and bool(args.coordinator)
    if together:  # with one, the parts gather their results at the end; else `cdjax merge`
        join_processes(args.coordinator, n_proc, proc)

    from cdjax import batch, io, study, sweep

    combined = args.out or args.resume
    if not combined:
        raise InputError("give a CONFIG and --out FILE.h5 (or --resume FILE.h5).")
    out = io.part_path(combined, proc, n_proc)
    run = _sweep_run(args, out)
    c, g = run.config, run.config.sweep
    mesh = batch.scene_mesh(jax.local_devices())
    if n_proc > 1:
        print(f"process {proc} of {n_proc}: {len(run.progress.scenes)} scenes -> {out}")
    print(
        f"cdjax sweep: {c.n_scenes} scenes = {' x '.join(f'{len(a)} {a.label}' for a in g.axes)}"
        f"{' x ' if g.axes else ''}{g.seeds} seeds, "
        f"N = {c.n_particles}, box {c.scene.box[0]}x{c.scene.box[1]} R, dt = {c.solver.dt} τ, "
        f"K = {c.solver.iterations}, {c.solver.dtype}, {mesh.devices.size} device(s) "
        f"{jax.devices()[0].device_kind}, contact slots {run.states.contacts.capacity}",
        flush=True,
    )
    res = study.advance(run, mesh=mesh, on_chunk=_sweep_monitor(c))
    progress = run.progress
    if n_proc > 1 and not together:
        if not progress.finished:
            print(f"interrupted; resume with: {_sweep_resume_command(combined, n_proc, proc)}")
            return 130
        print(
            f"part {proc} of {n_proc} finished -> {out}; "
            f"when every part is: cdjax merge {combined} --num-processes {n_proc}"
        )
        return 0
    if together:
        res = study.gather_parts(run, res, combined, n_proc)
    if not progress.finished:
        print(f"interrupted; resume with: {_sweep_resume_command(combined, 1, 0)}")
        return 130
    blocked = int(np.sum(res["blocked"]))
    first = sweep.points(c)[0].describe(seed=False) or "no axes"
    print(
        f"finished: {blocked}/{c.n_scenes} blocked, E = {res['porosity'].reshape(-1, g.seeds)[0].mean():.4f} "
        f"at the first grid point ({first}), wall {progress.wall_time:.0f} s -> {combined}"
    )
    return 0 if blocked == c.n_scenes else 3


def _merge(args: argparse.Namespace) -> int:
    import numpy as np

    from cdjax import io, sweep

    n = args.num_processes
    if n < 2:
        raise InputError(f"--num-processes {n}: merging needs the part files of a sweep split in 2 or more.")
    parts = [io.part_path(args.file, p, n) for p in range(n)]
    if args.parts_dir:
        parts = [str(Path(args.parts_dir) / Path(q).name) for q in parts]
    missing = [q for q in parts if not Path(q).exists()]
    if missing:
        raise InputError(f"missing part files: {', '.join(missing)}")
    io.check_writable(args.file)
    _refuse_existing(args.file, args.overwrite)
    res = sweep.merge_files(args.file, parts)
    print(
        f"merged {n} parts -> {args.file}: {int(np.sum(res['blocked']))}/{res['blocked'].size} blocked, "
        f"{int(np.sum(res['finished']))} finished"
    )
    return 0 if bool(np.all(res["finished"])) else 3


def _slim(args: argparse.Namespace) -> int:
    from cdjax import io

    _refuse_existing(args.out, args.overwrite)
    io.results_only(args.file, args.out)
    print(f"{args.file} -> {args.out} ({Path(args.out).stat().st_size / 2**20:.1f} MiB)")
    return 0


def _given(*options: tuple[str, object]) -> list[str]:
    """The names of the (name, value) ``options`` that were given (a value, a non-empty list)."""
    return [name for name, value in options if value]


def _numbers(text: str, option: str) -> list[float]:
    """ "0.8,0.75" → [0.8, 0.75], or an error naming ``option``."""
    try:
        return [float(v) for v in str(text).split(",")]
    except ValueError:
        raise InputError(f"{option} {text!r}: give numbers separated by commas, e.g. 0.8,0.75.") from None


def _load_axis(text: str) -> tuple[str, list[float]]:
    """ "pressure=0.0025,0.01" → ("pressure", [0.0025, 0.01])."""
    name, sep, values = text.partition("=")
    if not sep or not name.strip():
        raise InputError(f"--load {text!r}: give NAME=V1,V2,..., e.g. pressure=0.000625,0.0025.")
    return name.strip(), _numbers(values, f"--load {name.strip()}=")


def _fit(args: argparse.Namespace) -> int:
    import jax

    from cdjax import config as cfgmod
    from cdjax import fit, io, study

    known: list[fit.Step] = []
    start = None
    if args.resume:
        given = _given(
            ("CONFIG", args.config),
            ("--set", args.set),
            ("--free", args.free),
            ("--target-porosity", args.target_porosity),
            ("--target-sigma-plus", args.target_sigma_plus),
            ("--load", args.load),
            ("--tolerance", args.tolerance),
        )
        if given:
            raise InputError(
                f"--resume continues a fit with its stored config and targets: give no {', '.join(given)}."
            )
        stored = fit.read(args.resume, "`cdjax fit --resume`")
        if stored.status not in ("running", "interrupted"):
            raise InputError(f"{args.resume} holds a finished fit ({stored.status}): nothing to resume.")
        config, text, groups, targets = stored.config, stored.text, stored.groups, stored.targets
        known, start = stored.steps, stored.start
        args.out = args.out or args.resume
        io.check_writable(args.out)
        if Path(args.out).resolve() != Path(args.resume).resolve():
            _refuse_existing(args.out, args.overwrite)
        print(f"resuming {args.resume}: {len(known)} steps known", flush=True)
    else:
        required = (
            ("CONFIG", args.config),
            ("--free", args.free),
            ("--target-porosity", args.target_porosity),
            ("--out", args.out),
        )
        missing = [name for name, _ in required if name not in _given(*required)]
        if missing:
            raise InputError(f"give {', '.join(missing)} (or --resume FILE.h5).")
        config, text = cfgmod.load(fit.FitConfig, args.config, args.set)
        groups = fit.parse_free(args.free)
        targets = fit.Targets(
            porosity=_numbers(args.target_porosity, "--target-porosity"),
            sigma_zz_plus=None
            if args.target_sigma_plus is None
            else _numbers(args.target_sigma_plus, "--target-sigma-plus"),
            loads=[_load_axis(item) for item in args.load],
            tolerance=None if args.tolerance is None else _numbers(args.tolerance, "--tolerance"),
        )
        targets.validate([n for g in groups for n in g])
        io.check_writable(args.out)
        _refuse_existing(args.out, args.overwrite, f"cdjax fit --resume {args.out}")
    use_precision(config.solver.dtype, config.n_particles)
    f = config.fit
    print(
        f"cdjax fit: free {[','.join(g) for g in groups]} -> {targets.describe()}"
        + f"; N = {config.n_particles}, {f.seeds} seeds, horizon {f.horizon} τ, "
        f"smoothing {f.smoothing}, {f.optimizer}, device {jax.devices()[0].device_kind}",
        flush=True,
    )

    def on_step(result: fit.FitResult) -> None:
        fit.save(args.out, config, text, result)
        st = result.steps[-1]
        values = ", ".join(f"{','.join(g)} = {v:.4f}" for g, v in zip(result.groups, st.values, strict=True))
        means = ", ".join(f"{m:.4f} ± {e:.4f}" for m, e in zip(st.means, st.sems, strict=True))
        sigma = ", ".join(f"{m:.3f}" for m in st.sigma_means)
        grads = "; ".join(", ".join(f"{v:+.3g}" for v in row) for row in st.gradient_porosity)
        print(
            f"  step {len(result.steps):3d}  {values}  E = {means}  sigma+ = {sigma}  "
            f"dE/dθ = [{grads}]  loss = {st.loss:.3g}  {st.wall_s:.0f} s",
            flush=True,
        )

    with study.interruptible() as interrupted:
        result = fit.fit(config, groups, targets, start=start, on_step=on_step, stop=interrupted, known=known)
    print(f"{result.status}: {result.message}; {result.simulations} simulations -> {args.out}")
    return 0 if result.status == "converged" else 4


def _report(args: argparse.Namespace) -> int:
    from cdjax.report import report

    for path in report(args.file, args.out):
        print(path)
    return 0


def _render(args: argparse.Namespace) -> int:
    from cdjax.render import render

    for path in render(args.file, args.out, dpi=args.dpi):
        print(path)
    return 0


def _overwrite_flag(command: argparse.ArgumentParser) -> None:
    command.add_argument(
        "--overwrite", action="store_true", help="replace an existing output file (refused otherwise)"
    )


def _parser() -> argparse.ArgumentParser:
    """The command line's parser: one subcommand per command, each with its function."""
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
    _overwrite_flag(compact)
    compact.set_defaults(func=_compact)
    sw = sub.add_parser(
        "sweep", help="a porosity sweep over a grid of law/load parameters as one batched program"
    )
    sw.add_argument("config", nargs="?", help="TOML config, e.g. configs/fig5.toml")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    sw.add_argument("--out", help="result file (HDF5)")
    sw.add_argument("--resume", metavar="FILE", help="continue the sweep stored in FILE")
    _overwrite_flag(sw)
    sw.add_argument("--cpu-devices", type=int, default=0, help=CPU_DEVICES_HELP)
    sw.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="jax.distributed coordinator (process 0); without it each part runs alone (then: cdjax merge)",
    )
    sw.add_argument("--num-processes", type=int, default=1, help="processes (parts) sharing the sweep")
    sw.add_argument("--process-id", type=int, default=0, help="this process's number, 0 … num-processes − 1")
    sw.set_defaults(func=_sweep)
    mg = sub.add_parser("merge", help="combine the part files of a sweep run without a coordinator")
    mg.add_argument("file", help="combined sweep file FILE.h5 (parts: FILE.partPofN.h5)")
    mg.add_argument("--num-processes", type=int, required=True, help="number of parts N")
    mg.add_argument(
        "--parts-dir", help="folder of the part files (default: FILE's); e.g. results-only copies"
    )
    _overwrite_flag(mg)
    mg.set_defaults(func=_merge)
    sl = sub.add_parser("slim", help="results-only copy of a sweep file (no checkpoint; for archiving)")
    sl.add_argument("file", help="sweep file (HDF5)")
    sl.add_argument("--out", required=True, help="the copy (HDF5)")
    _overwrite_flag(sl)
    sl.set_defaults(func=_slim)
    ft = sub.add_parser("fit", help="fit friction thresholds to a target porosity (autodiff + optax)")
    ft.add_argument("config", nargs="?", help="TOML config with a [fit] section, e.g. configs/fit-small.toml")
    ft.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    ft.add_argument(
        "--target-porosity",
        help="target mean porosity E* in (0, 1); with --load one per load point, comma-separated",
    )
    ft.add_argument("--target-sigma-plus", help="also fit the mean σ⁺_zz (units of p; one per load point)")
    ft.add_argument(
        "--load",
        action="append",
        default=[],
        metavar="NAME=V1,V2,...",
        help="the load axis the targets lie on: a grid parameter and one value per target, e.g. "
        "pressure=0.000625,0.0025,0.01,0.04; repeat to zip more (dt=0.2,0.2,0.1,0.05)",
    )
    ft.add_argument("--tolerance", help="porosity tolerance, one or one per target (default fit.tolerance)")
    ft.add_argument(
        "--free",
        action="append",
        help="a free parameter (mu, mu_t, mu_n, f_coh, d_coh); repeat for more; 'mu_t,mu_n' ties them",
    )
    ft.add_argument("--out", help="result file (HDF5), rewritten after every step")
    ft.add_argument(
        "--resume",
        metavar="FILE",
        help="continue the interrupted fit stored in FILE (its steps are not run again)",
    )
    ft.add_argument("--cpu-devices", type=int, default=0, help=CPU_DEVICES_HELP)
    _overwrite_flag(ft)
    ft.set_defaults(func=_fit)
    rep_ = sub.add_parser("report", help="points, Fig. 5, Table 1, additivity, summary.json of a sweep")
    rep_.add_argument(
        "file",
        nargs="+",
        help="sweep result file (HDF5), or several part files of one sweep (their seeds together)",
    )
    rep_.add_argument("--out", required=True, help="output folder")
    rep_.set_defaults(func=_report)
    rend = sub.add_parser(
        "render", help="draw the initial and final configurations and the final contact forces of a run"
    )
    rend.add_argument("file", help="compaction result file (HDF5)")
    rend.add_argument("--out", required=True, help="output folder")
    rend.add_argument("--dpi", type=int, default=130, help="resolution of the PNG pictures [dots per inch]")
    rend.set_defaults(func=_render)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    args = _parser().parse_args(argv)
    if args.command in ("sweep", "fit"):  # the batch (a fit's deposits) is split over the cores
        use_cpu_devices(args.cpu_devices or None)
    try:
        return args.func(args)
    except InputError as err:  # FileFormatError included
        return _error(str(err))
    except OSError as err:  # a path that cannot be read or written
        return _error(f"{err.filename}: {err.strerror or err}" if err.filename else str(err))


def _error(message: str) -> int:
    """Report a user error as one line on stderr; the exit status 2."""
    line = " ".join(part.strip() for part in message.splitlines() if part.strip())
    print(f"cdjax: error: {line}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
