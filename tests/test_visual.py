"""The `show` picture, the pyvista conversion and the command line's error handling."""

import os

import numpy as np
import pytest

import cutcell_pic as cp
from cutcell_pic import cli
from cutcell_pic.visual import cells_to_pyvista, geometry_to_pyvista

HERE = os.path.dirname(os.path.abspath(__file__))
GEOMETRIES = os.path.join(os.path.dirname(HERE), "geometries")
SPHERE = os.path.join(GEOMETRIES, "sphere.stl")


@pytest.fixture(scope="module")
def sphere_cells():
    geom = cp.load_geometry(SPHERE)
    grid = cp.Grid(lo=(-0.06, -0.055, -0.052), hi=(0.06, 0.055, 0.052), shape=(5, 6, 7))
    return geom, cp.cut_cells(grid, geom)


def test_show_writes_a_picture_that_is_not_blank(tmp_path, capsys):
    import matplotlib.image

    out = tmp_path / "s.png"
    code = cli.main(["show", SPHERE, "--shape", "12", "12", "12", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "cut cells on Grid" in printed and str(out) in printed
    assert out.is_file() and out.stat().st_size > 10_000
    img = matplotlib.image.imread(str(out))[..., :3]
    assert img.shape[:2] == (800, 1600)
    assert img.std() > 0.15
    background = img[2, img.shape[1] // 4]  # top strip of the left subplot, away from the title
    differs = np.any(np.abs(img - background) > 0.05, axis=-1)
    assert differs.mean() > 0.2
    # both halves carry a picture
    assert differs[:, :800].mean() > 0.1 and differs[:, 800:].mean() > 0.1


def test_cells_to_pyvista_uses_vtk_cell_order(sphere_cells):
    _, cells = sphere_cells
    nx, ny, nz = cells.grid.shape
    mesh = cells_to_pyvista(cells)
    assert mesh.n_cells == nx * ny * nz
    assert tuple(mesh.dimensions) == (nx + 1, ny + 1, nz + 1)
    kappa = cells.volume_fraction
    # one off-diagonal cut cell: VTK cell n = i + nx (j + ny k) is grid cell (i, j, k)
    i, j, k = 3, 1, 4
    assert 0.0 < kappa[i, j, k] < 1.0, "pick a cut cell so that the check is not trivially 0 or 1"
    n = i + nx * (j + ny * k)
    assert kappa.ravel(order="C")[n] != kappa[i, j, k], "the check must tell C order from VTK order"
    centre = mesh.cell_centers().points[n]
    np.testing.assert_allclose(centre, cells.grid.cell_center_points()[i, j, k], rtol=0, atol=1e-12)
    assert mesh.find_closest_cell(centre) == n
    assert mesh.cell_data["volume_fraction"][n] == kappa[i, j, k]
    assert mesh.cell_data["cell_type"][n] == cells.cell_type[i, j, k]
    assert mesh.cell_data["wall_area"][n] == cells.wall_area[i, j, k]
    np.testing.assert_array_equal(mesh.cell_data["wall_normal"][n], cells.wall_normal[i, j, k])
    # and every cell
    back = np.asarray(mesh.cell_data["volume_fraction"]).reshape((nz, ny, nx)).transpose(2, 1, 0)
    np.testing.assert_array_equal(back, kappa)


def test_geometry_to_pyvista_keeps_facets_and_tags(sphere_cells):
    geom, _ = sphere_cells
    poly = geometry_to_pyvista(geom)
    assert poly.n_cells == geom.n_facets
    np.testing.assert_array_equal(poly.cell_data["tag"], geom.facet_tag)
    np.testing.assert_allclose(poly.points.reshape(-1, 3, 3), geom.triangles)


def test_missing_file_exits_2_naming_the_file(tmp_path, capsys):
    missing = tmp_path / "no_such_vessel.stl"
    code = cli.main(["show", str(missing), "--shape", "4", "4", "4", "--out", str(tmp_path / "m.png")])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ")
    assert "no_such_vessel.stl" in err
    assert "Traceback" not in err
    assert not (tmp_path / "m.png").exists()


def test_grid_missing_the_geometry_exits_2(tmp_path, capsys):
    code = cli.main(["show", SPHERE, "--shape", "4", "4", "4", "--lo", "1", "1", "1", "--hi", "2", "2", "2",
                     "--out", str(tmp_path / "m.png")])
    assert code == 2
    assert "misses the grid" in capsys.readouterr().err


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert cp.__version__ in capsys.readouterr().out


def test_padded_box():
    lo, hi = cli.grid_box(np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 4.0]]), 0.05)
    np.testing.assert_allclose(lo, [-0.05, -0.1, -0.2])
    np.testing.assert_allclose(hi, [1.05, 2.1, 4.2])
