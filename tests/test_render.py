"""Pictures of a compaction file (cdjax.render): spheres at their true size, the contact-force
network with its colours, widths and periodic cuts, and the CLI end to end on a small run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

from cdjax import render  # noqa: E402
from cdjax.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BOX = (10.0, 10.0)


def test_reading_and_drawing_import_neither_jax_nor_matplotlib():
    """In a fresh interpreter, importing the file readers (cdjax.io), the pictures
    (cdjax.render), the report and the seed statistics imports no JAX (reading and drawing
    a file need no scene), and matplotlib only once a figure is drawn."""
    code = (
        "import sys, cdjax.render, cdjax.io\n"
        "assert 'jax' not in sys.modules, 'cdjax.render or cdjax.io imports JAX'\n"
        "import cdjax.report, cdjax.statistics\n"
        "assert 'jax' not in sys.modules, 'cdjax.report or cdjax.statistics imports JAX'\n"
        "assert 'matplotlib' not in sys.modules, 'importing the modules imports matplotlib'\n"
    )
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


def circles(collection) -> tuple[np.ndarray, np.ndarray]:
    """Centres (M, 2) and radii (M,) of the circles of a PatchCollection, in data units."""
    boxes = [p.get_extents() for p in collection.get_paths()]
    centres = np.array([[0.5 * (b.x0 + b.x1), 0.5 * (b.y0 + b.y1)] for b in boxes])
    radii = np.array([0.25 * (b.width + b.height) for b in boxes])
    return centres, radii


def lengths(segments: list[np.ndarray]) -> np.ndarray:
    return np.array([np.linalg.norm(s[1] - s[0]) for s in segments])


@pytest.fixture
def ax():
    fig, ax = plt.subplots()
    yield ax
    plt.close(fig)


def test_spheres_are_circles_of_their_radius_in_data_units(ax):
    """Three touching spheres in the x–z projection: one circle each, centred on (x, z), of
    radius R in data units (the collection draws in data coordinates, not in points);
    painted far to near so the nearest sphere (smallest y) is on top."""
    x = np.array([[3.0, 4.0, 1.0], [5.0, 2.0, 1.0], [4.0, 3.0, 1.0 + np.sqrt(3.0)]])
    coll = render.draw_spheres(ax, x, BOX, "xz", np.array([1.0, 2.0, 2.0]))
    assert coll.get_transform() == ax.transData
    centres, radii = circles(coll)
    assert len(centres) == 3
    np.testing.assert_allclose(radii, 1.0, atol=1e-3)
    np.testing.assert_allclose(centres, x[[0, 2, 1]][:, [0, 2]], atol=1e-3)  # y = 4, 3, 2: far first
    # the same on y–z, with R = 0.5
    centres, radii = circles(render.draw_spheres(ax, x, BOX, "yz", radius=0.5))
    np.testing.assert_allclose(radii, 0.5, atol=1e-3)
    np.testing.assert_allclose(centres[:, 0], [2.0, 3.0, 4.0], atol=1e-3)  # x = 5, 4, 3: far first


def test_section_draws_the_cross_section_radius(ax):
    """A slab |y − 2.5| < 1: the sphere at y = 2 is cut at radius √(1 − 0.5²), the one at
    y = 2.5 at R, the one at y = 4 (outside the slab) is not drawn."""
    x = np.array([[3.0, 2.0, 1.0], [5.0, 2.5, 1.0], [7.0, 4.0, 1.0]])
    centres, radii = circles(render.draw_spheres(ax, x, BOX, "xz", slab=(2.5, 2.0)))
    order = np.argsort(centres[:, 0])
    np.testing.assert_allclose(centres[order, 0], [3.0, 5.0], atol=1e-3)
    np.testing.assert_allclose(radii[order], [np.sqrt(0.75), 1.0], atol=1e-3)


def test_spheres_cut_by_the_periodic_side_get_their_image(ax):
    """A sphere at x = 0.3 is drawn also at x = 10.3 (its image, cut by the side x = L); a
    sphere in the middle has no image."""
    x = np.array([[0.3, 5.0, 1.0], [5.0, 5.0, 1.0]])
    centres, radii = circles(render.draw_spheres(ax, x, BOX, "xz"))
    np.testing.assert_allclose(np.sort(centres[:, 0]), [0.3, 5.0, 10.3], atol=1e-3)
    np.testing.assert_allclose(radii, 1.0, atol=1e-3)


def test_force_network_colours_and_widths(ax):
    """Contacts with F_n = +2 (compressive), −1 (tensile), 0 (not drawn) and a floor contact
    (+0.5): one segment per drawn contact between the centres (to the floor plane for the
    wall contact), blue and red, widths ∝ |F_n|."""
    x = np.array([[2.0, 5.0, 1.0], [4.0, 5.0, 1.0], [3.0, 5.0, 1.0 + np.sqrt(3.0)]])
    i = np.array([0, 1, 0, 0])
    branch = np.array([x[1] - x[0], x[2] - x[1], x[2] - x[0], [0.0, 0.0, -1.0]])
    f = np.array([2.0, -1.0, 0.0, 0.5])
    lines = render.draw_force_network(ax, x, i, f, branch, BOX, "xz", max_width=4.0)
    seg = lines.get_segments()
    assert len(seg) == 3
    np.testing.assert_allclose(seg[0], [[2.0, 1.0], [4.0, 1.0]])
    np.testing.assert_allclose(seg[1], [[4.0, 1.0], [3.0, 1.0 + np.sqrt(3.0)]])
    np.testing.assert_allclose(seg[2], [[2.0, 1.0], [2.0, 0.0]])  # to the floor
    colours = [tuple(c) for c in lines.get_colors()]
    assert colours[0] == colours[2] == to_rgba(render.COMPRESSIVE)
    assert colours[1] == to_rgba(render.TENSILE) != colours[0]
    widths = np.asarray(lines.get_linewidths())
    np.testing.assert_allclose(widths, [4.0, 2.0, 1.0])  # largest |F| at max_width, ∝ |F|


def test_branch_across_the_periodic_boundary_is_cut():
    """Sphere i at x = 9.5, j at x = 0.5 (L = 10): the minimum-image branch (+1, 0, 0.5) is
    drawn as two pieces, each inside [0, L], meeting the sides, adding up to the projected
    branch length (never a line across the box)."""
    x = np.array([[9.5, 5.0, 1.0], [0.5, 5.2, 1.5]])
    branch = np.array([[1.0, 0.2, 0.5]])
    seg, contact = render.branch_segments(x[[0]], branch, BOX, "xz")
    assert len(seg) == 2 and list(contact) == [0, 0]
    assert np.all((seg[..., 0] >= 0.0) & (seg[..., 0] <= 10.0))
    np.testing.assert_allclose(seg[0], [[9.5, 1.0], [10.0, 1.25]])
    np.testing.assert_allclose(seg[1], [[0.0, 1.25], [0.5, 1.5]])  # ends on j's centre
    true = np.hypot(1.0, 0.5)
    assert np.sum(lengths(list(seg))) == pytest.approx(true)
    # drawn through draw_force_network: no drawn piece is longer than the branch
    fig, ax = plt.subplots()
    lines = render.draw_force_network(ax, x, np.array([0]), np.array([1.0]), branch, BOX, "xz")
    assert np.all(lengths(lines.get_segments()) <= true + 1e-12) and len(lines.get_segments()) == 2
    # the other way round, on y–z: i at y = 0.2 going to y = −0.3 ≡ 9.7
    seg, _ = render.branch_segments(np.array([[5.0, 0.2, 1.0]]), np.array([[0.0, -0.5, 0.0]]), BOX, "yz")
    np.testing.assert_allclose(seg, [[[0.2, 1.0], [0.0, 1.0]], [[10.0, 1.0], [9.7, 1.0]]], atol=1e-12)
    plt.close(fig)


def test_coordination_of_a_deposit_counts_periodic_and_floor_contacts():
    """A chain 0–1–2 across the side x = 0 (box 10) with sphere 0 on the floor, and a loose
    sphere 3 (0 and 1 on the floor): contacts 2, 3, 1, 0."""
    x = np.array([[9.5, 5.0, 1.0], [1.5, 5.0, 1.0], [1.5, 5.0, 3.0], [5.0, 5.0, 8.0]])
    np.testing.assert_array_equal(render.coordination_from_positions(x, BOX), [2, 3, 1, 0])
    # from a contact list (j = N floor, N + 1 piston)
    got = render.coordination_from_contacts(4, np.array([0, 0, 1, 2]), np.array([1, 4, 2, 5]))
    np.testing.assert_array_equal(got, [2, 2, 2, 0])


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("render") / "small.h5"
    code = main(
        [
            "compact",
            str(ROOT / "configs" / "quick.toml"),
            "--out",
            str(out),
            "--set",
            "scene.n_particles=24",
            "--set",
            "scene.box=[6.0, 6.0]",
            "--set",
            "rest.max_time=80.0",
        ]
    )
    assert code in (0, 3)  # blocked, or honestly not blocked after 80 τ
    return out


@pytest.mark.slow
def test_render_cli_writes_pictures_and_xyz(small_run: Path, tmp_path: Path):
    """``cdjax render`` writes both pictures (small PNGs) and the two extended-XYZ files."""
    pics = tmp_path / "pics"
    assert main(["render", str(small_run), "--out", str(pics), "--dpi", "60"]) == 0
    for name in ("configurations.png", "forces.png"):
        assert 2000 < (pics / name).stat().st_size < 300_000
        assert (pics / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    xyz = (pics / "final.xyz").read_text().splitlines()
    assert xyz[0] == "24" and 'pbc="T T F"' in xyz[1] and len(xyz) == 26
    with h5py.File(small_run) as f:
        final = np.asarray(f["final/positions"])
    np.testing.assert_allclose(np.array([line.split()[1:4] for line in xyz[2:]], float), final, atol=1e-7)
    assert len((pics / "initial.xyz").read_text().splitlines()) == 26


@pytest.mark.slow
def test_figures_of_a_run_draw_every_sphere_and_force(small_run: Path):
    """On the small run: the configuration panels draw every sphere (radius R in the
    projections, ≤ R in the sections) at one z scale; the force picture draws every contact
    of the file with a nonzero normal force (one piece each, two for a periodic crossing)
    and its legend counts the compressive and tensile ones."""
    data = render._read(small_run)
    n = len(data["final"])
    fig = render.configurations_figure(data)
    panels = [a for a in fig.axes if a.collections and a.get_xlabel()]
    assert len(panels) == 6
    assert len({a.get_ylim() for a in panels}) == 1  # shared z: initial and final at one scale
    for k, a in enumerate(panels):
        _, radii = circles(a.collections[0])
        if k % 3 == 2:  # sections
            assert np.all(radii <= 1.0 + 1e-3) and len(radii) < n
        else:
            assert len(radii) >= n and np.allclose(radii, 1.0, atol=1e-3)
    plt.close(fig)
    f = data["normal_force"]
    fig = render.forces_figure(data)
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert f"{int(np.sum(f > 0))} contacts" in texts[0] and "compressive" in texts[0]
    assert f"{int(np.sum(f < 0))} contacts" in texts[1] and "tensile" in texts[1]
    assert "F_coh" in fig.get_suptitle()
    scale = fig.legends[0].get_lines()[2]  # the width scale: a round force, at most 3 pt wide
    assert 0.5 <= scale.get_linewidth() <= 3.0 and "F_coh" in texts[2]
    for a in fig.axes:
        lines = a.collections[-1]
        assert len(lines.get_segments()) >= int(np.sum(f != 0))
        assert np.all(lengths(lines.get_segments()) <= np.max(np.linalg.norm(data["branch"], axis=1)) + 1e-6)
    plt.close(fig)


@pytest.mark.slow
def test_file_without_stored_contacts_gives_the_same_forces(small_run: Path, tmp_path: Path):
    """A file without ``final/contacts`` (an older layout): the forces and branch vectors are
    recomputed from the checkpointed state (measure.contact_forces / branch_vectors) and equal
    the ones the file stores; compressive is F_n > 0 in both."""
    stored = render._read(small_run)
    old = tmp_path / "old.h5"
    old.write_bytes(small_run.read_bytes())
    with h5py.File(old, "a") as f:
        del f["final/contacts"]
    again = render._read(old)
    for name in ("i", "j", "normal_force", "branch"):
        np.testing.assert_allclose(again[name], stored[name], rtol=1e-6, atol=1e-9)
    assert np.any(stored["normal_force"] != 0)
