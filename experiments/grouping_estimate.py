"""How many slot-steps a batch would save if its scenes did not share one contact buffer
(issue 32, item 2: "a batch that does not pay for its densest scene").

    python experiments/grouping_estimate.py PART.h5 [PART.h5 ...] [--groups 1 2 3 4 6 36]

Replays the contact counts that a sweep's parts recorded (``series/scene_*/n_contacts``,
sampled every ``output.series_every`` steps; each part one batch) through the buffer rule
of :func:`cdjax.buffers.contact_slots` — one buffer per group of scenes, allocated for the
group's contacts at the start and grown (×1.5 at least) when a member's contacts outgrow
it, never shrunk.  A scene runs until its own series ends (blocked or cut).  The cost of a
step is its contact slots (the Jacobi iterations go over all slots of a scene, used or not),
so the batch's cost is the sum over steps of its running scenes' slots:

* ``groups = 1``: the batch as cdjax runs it (every scene at the densest scene's slots);
* ``groups = G``: the scenes split into G groups of consecutive rank by their largest
  contact count (the best split one could choose knowing the outcome: an upper bound on
  what a grouping by a prediction would save);
* ``groups = B``: every scene its own buffer;
* ``exact``: every scene at exactly its contacts of the moment (no head room, no growth
  steps): the floor no buffer policy reaches.

Every group's growths are compiles of its own shape (counted).  Host-side numpy only.
Writes experiments/results/grouping_estimate.json.
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import h5py
import numpy as np
from benchlib import write_json

from cdjax.buffers import contact_slots

ROOT = Path(__file__).resolve().parents[1]


def contact_series(path: str) -> tuple[list[np.ndarray], int, int]:
    """Per scene of a part file: its contact counts at the sampled steps; the sampling
    interval in steps and N."""
    with h5py.File(path, "r") as f:
        series = [np.asarray(f["series"][name]["n_contacts"]) for name in sorted(f["series"])]
        config = f.attrs["config"]
    text = config if isinstance(config, str) else config.decode()
    cfg = tomllib.loads(text)
    return series, int(cfg["output"]["series_every"]), int(cfg["scene"]["n_particles"])


def group_cost(series: list[np.ndarray], members: list[int], n_spheres: int) -> tuple[float, int]:
    """Slot-samples of one group (sum over samples of running members × the group's
    slots) and the number of times its buffer grew."""
    length = max(len(series[k]) for k in members)
    counts = np.zeros((len(members), length), np.int64)
    running = np.zeros((len(members), length), bool)
    for row, k in enumerate(members):
        counts[row, : len(series[k])] = series[k]
        running[row, : len(series[k])] = True
    slots = contact_slots(int(counts[:, 0].max()), n_spheres)
    growths, cost = 0, 0.0
    for t in range(length):
        needed = int(counts[:, t].max())
        if needed > slots:
            slots = contact_slots(needed, n_spheres, slots)
            growths += 1
        cost += slots * int(running[:, t].sum())
    return cost, growths


def estimate(series: list[np.ndarray], n_spheres: int, groups: int) -> dict:
    """The batch's slot-samples with ``groups`` groups of consecutive rank by peak contacts."""
    order = np.argsort([int(s.max()) for s in series])
    parts = [list(map(int, p)) for p in np.array_split(order, groups) if len(p)]
    costs = [group_cost(series, p, n_spheres) for p in parts]
    return {"slot_samples": float(sum(c for c, _ in costs)), "growths": int(sum(g for _, g in costs))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("parts", nargs="+")
    parser.add_argument("--groups", nargs="*", type=int, default=[1, 2, 3, 4, 6, 36])
    parser.add_argument("--out", default=str(ROOT / "experiments" / "results" / "grouping_estimate.json"))
    args = parser.parse_args(argv)

    rows = []
    for path in args.parts:
        series, every, n = contact_series(path)
        shared = estimate(series, n, 1)["slot_samples"]
        row = {"part": Path(path).name, "scenes": len(series), "series_every": every, "by_groups": {}}
        for g in sorted(set(args.groups)):
            e = estimate(series, n, min(g, len(series)))
            e["ratio_to_shared"] = e["slot_samples"] / shared
            row["by_groups"][str(g)] = e
        exact = float(sum(np.sum(s) for s in series))
        row["exact_ratio_to_shared"] = exact / shared
        rows.append(row)
        text = "  ".join(
            f"G={g}: {v['ratio_to_shared']:.3f} ({v['growths']} growths)" for g, v in row["by_groups"].items()
        )
        print(f"{row['part']}: {text}  exact: {row['exact_ratio_to_shared']:.3f}")
    mean = {
        g: float(np.mean([r["by_groups"][g]["ratio_to_shared"] for r in rows])) for g in rows[0]["by_groups"]
    }
    result = {
        "what": "slot-steps of a batch with its scenes' contact buffers split into G groups (by peak "
        "contacts, chosen knowing the outcome), relative to one shared buffer (G = 1, cdjax)",
        "parts": rows,
        "mean_ratio_by_groups": mean,
        "mean_exact_ratio": float(np.mean([r["exact_ratio_to_shared"] for r in rows])),
    }
    print(
        "mean over parts: "
        + "  ".join(f"G={g}: {v:.3f}" for g, v in mean.items())
        + f"  exact: {result['mean_exact_ratio']:.3f}"
    )
    write_json(Path(args.out), result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
