"""Pictures of a compaction file: the deposit and the compacted packing (like the paper's
Fig. 4), the final contact-force network (the picture behind Table 1's σ⁺/σ⁻), and
extended-XYZ exports.

Units: lengths in R (sphere radius), forces in F_coh.  The box is periodic in x and y.

The drawing functions (:func:`draw_spheres`, :func:`draw_force_network`) are pure: arrays in,
artists added to a matplotlib axes and returned; :func:`render` reads the file and writes the
pictures.  Spheres are drawn as circles in data units (their true size), never as markers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cdjax import io
from cdjax.geometry import deposit_porosity

PLANES = {"xz": (0, 2, 1), "yz": (1, 2, 0)}  # plane → (horizontal axis, vertical axis, depth axis)
COMPRESSIVE = "tab:blue"
TENSILE = "tab:red"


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


# --- geometry (pure numpy) ---------------------------------------------------------------


def wrap(positions: np.ndarray, box: tuple[float, float]) -> np.ndarray:
    """``positions`` (N, 3) with x, y mapped into [0, Lx) × [0, Ly) (z unchanged), in R."""
    x = np.array(positions, dtype=np.float64, copy=True)
    x[:, :2] = np.mod(x[:, :2], np.asarray(box, np.float64))
    return x


def coordination_from_positions(
    positions: np.ndarray, box: tuple[float, float], radius: float = 1.0, tol: float = 1e-3
) -> np.ndarray:
    """(N,) number of touching neighbours of each sphere, the floor included.

    Two spheres touch when their minimum-image centre distance is ≤ 2R + ``tol``; a sphere
    touches the floor when z ≤ R + ``tol`` (lengths in R).  Meant for the ballistic
    deposit, whose spheres stick exactly at contact.
    """
    x = np.asarray(positions, np.float64)
    period = np.asarray(box, np.float64)
    count = np.zeros(len(x), np.int64)
    for start in range(0, len(x), 512):
        d = x[start : start + 512, None, :] - x[None, :, :]
        d[..., :2] -= period * np.round(d[..., :2] / period)
        touching = np.sum(d * d, -1) <= (2.0 * radius + tol) ** 2
        touching[np.arange(len(touching)), start + np.arange(len(touching))] = False
        count[start : start + 512] = touching.sum(1)
    return count + (x[:, 2] <= radius + tol)


def coordination_from_contacts(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(N,) number of contacts of each sphere from contact lists ``i``, ``j`` (C,) (j = N floor,
    N + 1 piston; wall contacts count for sphere i)."""
    i = np.asarray(i, np.int64)
    j = np.asarray(j, np.int64)
    return np.bincount(i, minlength=n)[:n] + np.bincount(j[j < n], minlength=n)[:n]


def sphere_circles(
    positions: np.ndarray,
    box: tuple[float, float],
    plane: str = "xz",
    radius: float = 1.0,
    slab: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The circles that show the spheres in ``plane``, far to near (painter's order).

    Without ``slab`` every sphere is projected on the plane (a circle of radius R).  With
    ``slab = (centre, thickness)`` only spheres whose centre lies within the slab
    |depth − centre| < thickness/2 are kept, each drawn as its cross-section with the slab's
    mid-plane: radius √(R² − (depth − centre)²) (spheres that miss the mid-plane drop out).
    The periodic images of spheres cut by the box's side (within R of it) are added, so a
    picture clipped to [0, L] shows the periodic packing seamlessly.

    Returns:
      centres: (M, 2) in-plane centres (horizontal, z), in R.
      radii: (M,) circle radii, in R.
      index: (M,) the sphere each circle shows.
      depth: (M,) the out-of-plane coordinate (viewer at −∞: small depth is near), in R.
    """
    h, v, d = PLANES[plane]
    x = wrap(positions, box)
    index = np.arange(len(x))
    radii = np.full(len(x), float(radius))
    if slab is not None:
        centre, thickness = slab
        offset = x[:, d] - centre
        offset -= box[d] * np.round(offset / box[d])  # the slab is periodic in depth too
        keep = (np.abs(offset) < 0.5 * thickness) & (np.abs(offset) < radius)
        index, radii = index[keep], np.sqrt(radius**2 - offset[keep] ** 2)
    period = box[h]
    u, z, depth = x[index, h], x[index, v], x[index, d]
    parts = [(u, z, radii, index, depth)]
    for shift, near in ((period, u < radii), (-period, u > period - radii)):
        parts.append((u[near] + shift, z[near], radii[near], index[near], depth[near]))
    u, z, radii, index, depth = (np.concatenate(a) for a in zip(*parts, strict=True))
    order = np.argsort(-depth, kind="stable")
    return np.stack([u, z], 1)[order], radii[order], index[order], depth[order]


def branch_segments(
    start: np.ndarray, branch: np.ndarray, box: tuple[float, float], plane: str = "xz"
) -> tuple[np.ndarray, np.ndarray]:
    """The line pieces that show branch vectors in ``plane``, cut at the periodic boundary.

    Contact c runs from ``start[c]`` (the centre of sphere i, (C, 3), in R) along
    ``branch[c]`` (the minimum-image vector to sphere j's centre or to the wall point, (C, 3),
    in R).  A branch that leaves [0, L) in the plane's horizontal axis is cut where it
    crosses the side: one piece up to the side, the other from the opposite side to the
    wrapped image of its end.  The pieces of a contact add up to its projected length.

    Returns:
      segments: (S, 2, 2) piece end points (horizontal, z), in R.
      contact: (S,) the contact each piece belongs to.
    """
    h, v, _ = PLANES[plane]
    period = box[h]
    p = wrap(start, box)[:, [h, v]]
    b = np.asarray(branch, np.float64)[:, [h, v]]
    e = p + b
    shift = np.where(e[:, 0] < 0.0, period, np.where(e[:, 0] >= period, -period, 0.0))
    cross = shift != 0.0
    side = np.where(shift > 0, 0.0, period)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cross, (side - p[:, 0]) / np.where(cross, b[:, 0], 1.0), 1.0)
    m = p + t[:, None] * b  # the crossing point (the end for the others)
    first = np.stack([p, m], 1)
    offset = np.stack([shift, np.zeros_like(shift)], 1)
    second = np.stack([m + offset, e + offset], 1)[cross]
    contact = np.arange(len(p))
    return np.concatenate([first, second]), np.concatenate([contact, contact[cross]])


# --- drawing (pure: arrays in, artists added to ``ax`` and returned) ------------------------


def draw_spheres(
    ax: Any,
    positions: np.ndarray,
    box: tuple[float, float],
    plane: str = "xz",
    values: np.ndarray | None = None,
    *,
    radius: float = 1.0,
    slab: tuple[float, float] | None = None,
    cmap: Any = None,
    norm: Any = None,
    color: Any = "0.8",
    depth_fade: float = 0.55,
    edgecolor: Any = "0.15",
    linewidth: float = 0.3,
) -> Any:
    """Draw the spheres as circles of their true size in data units (see :func:`sphere_circles`).

    Args:
      ax: matplotlib axes.
      positions: (N, 3) centres, in R.
      box: (Lx, Ly), in R.
      plane: "xz" (seen along +y) or "yz" (seen along +x).
      values: (N,) numbers to colour by (e.g. coordination) with ``cmap`` and ``norm``; None:
        every sphere in ``color``.
      radius: sphere radius R.
      slab: (centre, thickness) in R of the depth axis: a section instead of a projection.
      depth_fade: in a projection, the farthest spheres are mixed this much with white (a
        depth cue); 0 for none.  Sections are not faded.
    Returns:
      The ``PatchCollection`` of ``Circle`` patches (its paths are in data units).
    """
    import matplotlib as mpl
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    centres, radii, index, depth = sphere_circles(positions, box, plane, radius, slab)
    if values is None:
        rgba = np.tile(mpl.colors.to_rgba(color), (len(index), 1))
    else:
        cmap = mpl.colormaps["viridis"] if cmap is None else cmap
        v = np.asarray(values, np.float64)
        norm = mpl.colors.Normalize(v.min(), v.max()) if norm is None else norm
        rgba = np.asarray(cmap(norm(v[index])))
    if slab is None and depth_fade > 0 and len(depth):
        span = box[PLANES[plane][2]]
        fade = depth_fade * np.clip(depth / span, 0.0, 1.0)[:, None]
        rgba[:, :3] = rgba[:, :3] * (1.0 - fade) + fade
    patches = [Circle((float(u), float(z)), float(r)) for (u, z), r in zip(centres, radii, strict=True)]
    collection = PatchCollection(
        patches, facecolors=rgba, edgecolors=edgecolor, linewidths=linewidth, match_original=False
    )
    ax.add_collection(collection)
    return collection


def draw_force_network(
    ax: Any,
    positions: np.ndarray,
    i: np.ndarray,
    normal_force: np.ndarray,
    branch: np.ndarray,
    box: tuple[float, float],
    plane: str = "xz",
    *,
    max_width: float = 3.0,
    force_scale: float | None = None,
) -> Any:
    """Draw the normal contact forces as lines between the contact's ends (projected on
    ``plane``, cut at the periodic boundary: :func:`branch_segments`).

    Args:
      ax: matplotlib axes.
      positions: (N, 3) sphere centres, in R.
      i: (C,) the first sphere of each contact.
      normal_force: (C,) F_n in F_coh, repulsive (compressive) positive (as
        :func:`cdjax.measure.contact_forces`); compressive contacts are drawn in
        ``COMPRESSIVE``, tensile ones in ``TENSILE``, zero forces not at all.
      branch: (C, 3) branch vectors from sphere i (to sphere j's minimum image, or to the
        wall point: :func:`cdjax.measure.branch_vectors`), in R.
      max_width: line width in points of the largest |F_n| (or of ``force_scale``).
      force_scale: |F_n| drawn ``max_width`` wide, in F_coh (default: the largest |F_n|).
    Returns:
      The ``LineCollection`` (line width ∝ |F_n|).
    """
    from matplotlib.collections import LineCollection

    f = np.asarray(normal_force, np.float64)
    keep = f != 0.0
    start = np.asarray(positions, np.float64)[np.asarray(i, np.int64)[keep]]
    segments, contact = branch_segments(start, np.asarray(branch, np.float64)[keep], box, plane)
    f = f[keep][contact]
    scale = float(np.max(np.abs(f))) if force_scale is None and len(f) else (force_scale or 1.0)
    lines = LineCollection(
        segments,
        colors=np.where(f > 0, COMPRESSIVE, TENSILE).tolist(),
        linewidths=max_width * np.abs(f) / scale,
        capstyle="round",
    )
    ax.add_collection(lines)
    return lines


def _panels(
    widths: list[float],
    top: float,
    size: tuple[float, float],
    margins: tuple[float, float, float, float] = (0.6, 0.15, 0.5, 0.75),
    gap: float = 0.22,
) -> tuple[Any, list[Any]]:
    """A row of equal-aspect panels of data widths ``widths`` and height ``top`` (in R),
    sharing z, at one scale chosen so that the panels fit ``size`` (inches): the figure is
    cut to the panels (no empty strips).  ``margins`` = (left, right, bottom, top) in
    inches, ``gap`` between panels in inches."""
    import matplotlib.pyplot as plt

    left, right, bottom, head = margins
    gaps = gap * (len(widths) - 1)
    scale = min((size[0] - left - right - gaps) / sum(widths), (size[1] - bottom - head) / top)
    fig_w = left + right + gaps + scale * sum(widths)
    fig_h = bottom + head + scale * top
    fig = plt.figure(figsize=(fig_w, fig_h))
    axes: list[Any] = []
    x = left
    for w in widths:
        rect = (x / fig_w, bottom / fig_h, scale * w / fig_w, scale * top / fig_h)
        axes.append(fig.add_axes(rect, sharey=axes[0] if axes else None))
        x += scale * w + gap
    return fig, axes


def _frame(ax: Any, width: float, top: float, plane: str, label_z: bool) -> None:
    """Limits, equal aspect, labels in R, few ticks (so that none overlap)."""
    from matplotlib.ticker import MaxNLocator

    ax.set_xlim(0.0, width)
    ax.set_ylim(0.0, top)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(f"{plane[0]} [R]")
    ax.xaxis.set_major_locator(MaxNLocator(nbins=4, integer=True, prune="upper"))
    ax.yaxis.set_major_locator(MaxNLocator(nbins=8, integer=True))
    if label_z:
        ax.set_ylabel("z [R]")
    else:
        ax.tick_params(labelleft=False)
    ax.tick_params(labelsize=8)


def _piston(ax: Any, width: float, height: float, top: float) -> None:
    """The piston at ``height``: a thick line, a grey band above, labelled."""
    ax.axhline(height, color="0.2", lw=1.5)
    ax.fill_between([0.0, width], height, top, color="0.92", lw=0.0)
    if top - height > 0.2 * width:
        ax.text(0.5 * width, height + 0.5, "piston", ha="center", va="bottom", fontsize=8, color="0.3")


# --- the pictures of a file -------------------------------------------------------------


def _read(path: str | Path) -> dict[str, Any]:
    """What the pictures need from a compaction file (positions in R, forces in F_coh)."""
    run = io.read_run(path, "`cdjax render`")
    cfg = run.config
    data: dict[str, Any] = {
        "initial": np.asarray(run.initial, np.float64),
        "final": np.asarray(run.final, np.float64),
        "h_final": float(run.final_attrs["piston_height"]),
        "time": float(run.final_attrs["time"]),
        "box": (float(cfg["scene.box"][0]), float(cfg["scene.box"][1])),
        "porosity": float(run.results["porosity"]),
        "status": str(run.attrs["status"]),
        "mu_t": float(cfg["law.mu_t"]),
        "mu_n": float(cfg["law.mu_n"]),
        "pressure": float(cfg["piston.pressure"]),
        "sigma_plus": float(run.results.get("sigma_zz_plus", np.nan)),
        "sigma_minus": float(run.results.get("sigma_zz_minus", np.nan)),
    }
    contacts = run.contacts if run.contacts is not None else _recomputed_contacts(path)
    for name in ("i", "j", "normal", "normal_force", "force", "branch"):
        data[name] = contacts[name]
    tangential = data["force"] - data["normal_force"][:, None] * data["normal"]
    # force-carrying contacts, as measure.contact_statistics counts them
    data["carrying"] = (data["normal_force"] != 0) | (np.sum(tangential**2, -1) > 0)
    return data


def _recomputed_contacts(path: str | Path) -> dict[str, np.ndarray]:
    """The final contacts of a compaction file from a cdjax that did not store them,
    recomputed from its checkpointed state (:func:`cdjax.study.recompute_contacts`).
    The one path of render that needs JAX and the scene builder: imported here only, so
    that drawing a current file imports neither."""
    from cdjax.study import recompute_contacts

    return recompute_contacts(path)


def configurations_figure(data: dict[str, Any]) -> Any:
    """Initial deposit and final packing side by side at one scale (shared z, cropped to the
    deposit's height): for each, the x–z and y–z projections of all spheres (far ones paler)
    and the section through y = Ly/2, coloured by the number of contacts per sphere (the
    deposit's: touching within 1e-3 R, the floor included; the final state's: the
    force-carrying contacts of the file, walls included).  ``data``: as :func:`_read`."""
    import matplotlib as mpl

    box = data["box"]
    lx, ly = box
    initial, final = data["initial"], data["final"]
    n = len(final)
    h_initial = float(np.max(initial[:, 2])) + 1.0
    top = max(h_initial, data["h_final"]) + 0.5
    c_init = coordination_from_positions(initial, box)
    carrying = data["carrying"]
    c_final = coordination_from_contacts(n, data["i"][carrying], data["j"][carrying])
    k_max = int(max(c_init.max(), c_final.max(), 4))
    cmap = mpl.colormaps["viridis"].resampled(k_max + 1)
    norm = mpl.colors.BoundaryNorm(np.arange(-0.5, k_max + 1.0), k_max + 1)
    e_initial = deposit_porosity(initial, box)
    slab = (0.5 * ly, 2.0)
    section = f"section\n|y − {slab[0]:g}| < R"
    panels = [
        (f"a) deposit, x–z\nE = {e_initial:.3f}", initial, "xz", None, None),
        ("a) deposit, y–z\nprojection", initial, "yz", None, None),
        (f"a) deposit, {section}", initial, "xz", slab, None),
        (f"b) final, x–z\nE = {data['porosity']:.3f}", final, "xz", None, data["h_final"]),
        ("b) final, y–z\nprojection", final, "yz", None, data["h_final"]),
        (f"b) final, {section}", final, "xz", slab, data["h_final"]),
    ]
    widths = [lx if plane == "xz" else ly for _, _, plane, _, _ in panels]
    fig, axes = _panels(widths, top, (10.0, 8.5), margins=(0.6, 1.1, 0.5, 1.0))
    for k, (ax, (title, x, plane, slab_k, piston)) in enumerate(zip(axes, panels, strict=True)):
        values = c_init if x is initial else c_final
        draw_spheres(ax, x, box, plane, values, slab=slab_k, cmap=cmap, norm=norm)
        if piston is not None:
            _piston(ax, widths[k], piston, top)
        _frame(ax, widths[k], top, plane, label_z=k == 0)
        ax.set_title(title, fontsize=8)
    _, y0, x1, y1 = axes[-1].get_position().extents
    cax = fig.add_axes((x1 + 0.015, y0 + 0.2 * (y1 - y0), 0.015, 0.6 * (y1 - y0)))
    bar = fig.colorbar(mpl.cm.ScalarMappable(norm=norm, cmap=cmap), cax=cax)
    bar.set_ticks(np.arange(k_max + 1))
    bar.set_label("contacts per sphere (walls included)", fontsize=8)
    bar.ax.tick_params(labelsize=8)
    fig.suptitle(
        f"{n} spheres, box {lx:g} R × {ly:g} R (periodic), μ_t = {data['mu_t']:g}, μ_n = {data['mu_n']:g}, "
        f"{data['status']} at t = {data['time']:g} τ\ncolour: contacts per sphere (deposit: touching within "
        f"1e-3 R; final: force-carrying contacts); projections: far spheres paler",
        fontsize=9,
    )
    return fig


def forces_figure(data: dict[str, Any]) -> Any:
    """The normal contact forces of the final state (last step) on x–z and y–z, all contacts
    projected over the box's depth, compressive blue, tensile red, width ∝ |F_n| (F_coh),
    over the spheres' outlines.  ``data``: as :func:`_read`."""
    from matplotlib.lines import Line2D

    box = data["box"]
    lx, ly = box
    final, f = data["final"], data["normal_force"]
    h = data["h_final"]
    top = h + 0.5
    n_plus, n_minus = int(np.sum(f > 0)), int(np.sum(f < 0))
    f_max = float(np.max(np.abs(f))) if len(f) else 1.0
    fig, axes = _panels([lx, ly], top, (10.0, 8.0), margins=(0.6, 0.15, 0.9, 0.75))
    for k, (ax, plane) in enumerate(zip(axes, ("xz", "yz"), strict=True)):
        draw_spheres(ax, final, box, plane, None, color="0.93", edgecolor="0.8", depth_fade=0.0)
        draw_force_network(ax, final, data["i"], f, data["branch"], box, plane, force_scale=f_max)
        ax.axhline(h, color="0.2", lw=1.5)
        ax.axhline(0.0, color="0.2", lw=1.5)
        width = lx if plane == "xz" else ly
        _frame(ax, width, top, plane, label_z=k == 0)
        ax.set_title(f"{plane[0]}–z projection", fontsize=9)
    ref = _round_down(f_max)  # a round force for the width scale, drawn at most 3 pt wide
    handles = [
        Line2D([], [], color=COMPRESSIVE, lw=3.0, label=f"compressive F_n > 0: {n_plus} contacts"),
        Line2D([], [], color=TENSILE, lw=3.0, label=f"tensile F_n < 0: {n_minus} contacts"),
        Line2D([], [], color="0.3", lw=3.0 * ref / f_max, label=f"|F_n| = {ref:g} F_coh"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(
        f"Final normal contact forces [F_coh] (last step; walls included), width ∝ |F_n|, "
        f"max |F_n| = {f_max:.3g} F_coh\n"
        f"load p = {data['pressure']:g} F_coh/R²; the file's results: σ⁺_zz = "
        f"{data['sigma_plus']:.3g} p, σ⁻_zz = {data['sigma_minus']:.3g} p",
        fontsize=9,
    )
    return fig


def _round_down(value: float) -> float:
    """The largest 1, 2 or 5 × 10^k not above ``value`` (> 0); 1 for ``value`` ≤ 0."""
    if not value > 0:
        return 1.0
    power = 10.0 ** np.floor(np.log10(value))
    return float(max(m * power for m in (1.0, 2.0, 5.0) if m * power <= value * (1 + 1e-12)))


def render(path: str | Path, out_dir: str | Path, dpi: int = 130) -> list[Path]:
    """Draw a compaction file: ``configurations.png`` (the initial deposit and the final
    packing, like the paper's Fig. 4), ``forces.png`` (the final normal contact forces), and
    ``initial.xyz``/``final.xyz`` (extended XYZ).  Returns the files written."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("cdjax render needs matplotlib: pip install 'cdjax[plot]'") from err
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = _read(path)
    h_initial = float(np.max(data["initial"][:, 2])) + 1.0
    written = []
    for name, x, h in (("initial", data["initial"], h_initial), ("final", data["final"], data["h_final"])):
        written.append(out / f"{name}.xyz")
        write_xyz(written[-1], x, data["box"], h, comment=f"stage={name}")
    for name, make in (("configurations.png", configurations_figure), ("forces.png", forces_figure)):
        fig = make(data)
        written.append(out / name)
        _save_png(fig, written[-1], dpi)
        plt.close(fig)
    return written


def _save_png(fig: Any, path: Path, dpi: int) -> None:
    """Save ``fig`` as a 256-colour PNG (a third of the size of the RGBA one), atomically."""
    from io import BytesIO

    from PIL import Image

    buffer = BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
    image = Image.open(BytesIO(buffer.getvalue())).convert("RGB").quantize(256)
    tmp = Path(str(path) + ".tmp")
    image.save(tmp, format="PNG", optimize=True)
    tmp.replace(path)
