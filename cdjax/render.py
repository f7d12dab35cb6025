"""Pictures of a compaction file: Fig. 4-like 3D views and extended-XYZ exports."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np


def write_xyz(
    path: str | Path,
    positions: np.ndarray,
    box: tuple[float, float],
    height: float,
    radius: float = 1.0,
    comment: str = "",
) -> None:
    """Extended XYZ (opens in OVITO and ParaView): species, position, radius; the cell is
    Lx × Ly × height, periodic in x and y."""
    lx, ly = box
    lines = [
        str(len(positions)),
        f'Lattice="{lx} 0 0 0 {ly} 0 0 0 {height}" Properties=species:S:1:pos:R:3:radius:R:1 '
        f'pbc="T T F" {comment}'.rstrip(),
    ]
    lines += [f"S {x:.8f} {y:.8f} {z:.8f} {radius:.6f}" for x, y, z in positions]
    tmp = Path(str(path) + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)


def draw(ax: object, positions: np.ndarray, box: tuple[float, float], height: float, title: str) -> None:
    """A 3D scatter of the spheres, coloured by height, with the box edges up to ``height``."""
    import matplotlib.pyplot as plt

    lx, ly = box
    size = (0.6 * 72.0 * 2.0 * 4.0 / max(lx, ly, height)) ** 2  # ~0.6 of a sphere, to see through
    ax.scatter(
        positions[:, 0],
        positions[:, 1],
        positions[:, 2],
        c=positions[:, 2],
        cmap=plt.cm.viridis,
        s=size,
        depthshade=True,
        edgecolors="none",
    )
    for x in (0, lx):
        for y in (0, ly):
            ax.plot([x, x], [y, y], [0, height], color="0.6", lw=0.5)
    for z in (0, height):
        ax.plot([0, lx, lx, 0, 0], [0, 0, ly, ly, 0], [z] * 5, color="0.6", lw=0.5)
    ax.set_xlim(0, lx)
    ax.set_ylim(0, ly)
    ax.set_zlim(0, height)
    ax.set_box_aspect((lx, ly, height))
    ax.set_xlabel("x [R]")
    ax.set_ylabel("y [R]")
    ax.set_zlabel("z [R]")
    ax.set_title(title)


def render(path: str | Path, out_dir: str | Path) -> list[Path]:
    """Draw the initial and final configurations of a compaction file (like the paper's
    Fig. 4) and export both as extended XYZ.  Returns the files written."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("cdjax render needs matplotlib: pip install 'cdjax[plot]'") from err
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "r") as f:
        initial = np.asarray(f["initial/positions"])
        final = np.asarray(f["final/positions"])
        h_final = float(f["final"].attrs["piston_height"])
        box = (float(f["config"].attrs["scene.box"][0]), float(f["config"].attrs["scene.box"][1]))
        porosity = float(f["results"].attrs["porosity"])
        status = str(f.attrs["status"])
        mu_t = float(f["config"].attrs["law.mu_t"])
        mu_n = float(f["config"].attrs["law.mu_n"])
    h_initial = float(np.max(initial[:, 2])) + 1.0
    written = []
    for name, x, h in (("initial", initial, h_initial), ("final", final, h_final)):
        written.append(out / f"{name}.xyz")
        write_xyz(written[-1], x, box, h, comment=f"stage={name}")
    fig = plt.figure(figsize=(9, 6))
    top = max(h_initial, h_final)
    for k, (name, x, h) in enumerate(
        (
            ("a) initial deposit", initial, h_initial),
            (f"b) final, E = {porosity:.3f} ({status})", final, h_final),
        )
    ):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        draw(ax, x, box, top, name)  # same scale: the compaction is visible
        ax.plot([0, box[0], box[0], 0, 0], [0, 0, box[1], box[1], 0], [h] * 5, color="tab:red", lw=1.0)
    fig.suptitle(f"{len(final)} spheres, μ_t = {mu_t}, μ_n = {mu_n}")
    fig.tight_layout()
    written.append(out / "configurations.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written
