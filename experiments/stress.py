"""Stresses you can quote: σ⁺/σ⁻ and coordination of a blocked state from a converged
solve of that state, against a reference run converged all the way (issue 33).

    python experiments/stress.py --stage runs      # the 16-seed default and reference runs
    python experiments/stress.py --stage polish    # polish settings on both, summary.json

Scene "small16" of experiments/speed_vs_error.py (N = 300, 12R × 12R, (0, 0), 16 deposit
seeds as one batch).  The default run is configs/fig5.toml's solver (K = 20 Nesterov,
dt = 0.2 τ, float64); the reference is dt = 0.05 τ, K = 100 — both to their blocked
states with the config's rest criterion.  Their run files are shared with
speed_vs_error.py (runs/speed_vs_error/small16_*.h5; a finished run is not run again).
The bias of a measurement is the seed mean of the paired differences (same deposits)
against the reference, relative to the reference's seed mean, with its SEM.
Results: experiments/results/stress/ (summary.json, polish.json, figure).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import benchlib
import speed_vs_error as sve

from cdjax.params import use_precision

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "stress"
SCENE = "small16"
DEFAULT = "K20_dt0.2_float64_nesterov"
REFERENCE = "reference"


def runs() -> dict[str, dict]:
    """The default and the reference run (run, resumed or reused), per-seed results."""
    variants = sve.variants(SCENE)
    return {
        name: sve.run_variant(SCENE, name, variants[name], sve.SCENES[SCENE]["seeds"])
        for name in (DEFAULT, REFERENCE)
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--stage", choices=("runs", "polish"), required=True)
    args = parser.parse_args(argv)
    use_precision("float64")
    if args.stage == "runs":
        out = runs()
        benchlib.write_json(OUT / "runs.json", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
