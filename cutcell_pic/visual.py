"""Pictures of the cut cells with pyvista (off-screen; no display needed).

`cells_to_pyvista` and `geometry_to_pyvista` turn a `CutCells` and a `Geometry` into pyvista
data sets (reusable for VTK output: ``cells_to_pyvista(cells).save("cells.vtr")``);
`render_cut_cells` writes a PNG that lets a person check the cut: on the left the surface with
the cut cells drawn as boxes coloured by their volume fraction κ, on the right one layer of
cells through the middle of the grid with κ of every cell, the grid lines and the line where
the surface crosses that layer.

Cell arrays of `CutCells` are (nx, ny, nz) in C order; VTK numbers cells with x fastest, so
they are flattened in Fortran order here (``a.ravel(order="F")``).
"""

from __future__ import annotations

import os

import numpy as np

from .cutcell import COVERED, CUT, REGULAR, CutCells
from .geometry import Geometry

KAPPA_CMAP = "viridis"
SURFACE_COLOR = "lightgrey"
SLICE_LINE_COLOR = "red"
AXES = "xyz"


def _pyvista():
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


def _font_file() -> str | None:
    """A TrueType font with Greek letters (VTK's built-in fonts drop κ): matplotlib's DejaVu Sans."""
    try:
        import matplotlib
    except ImportError:  # pragma: no cover - matplotlib is a dependency
        return None
    path = os.path.join(os.path.dirname(matplotlib.__file__), "mpl-data", "fonts", "ttf", "DejaVuSans.ttf")
    return path if os.path.isfile(path) else None


def _fortran(a: np.ndarray) -> np.ndarray:
    """Flatten an (nx, ny, nz[, c]) cell array into VTK cell order (x fastest)."""
    a = np.asarray(a)
    if a.ndim == 4:
        return np.stack([a[..., c].ravel(order="F") for c in range(a.shape[-1])], axis=1)
    return a.ravel(order="F")


def cells_to_pyvista(cells: CutCells):
    """The grid of ``cells`` as a `pyvista.RectilinearGrid` with the cut-cell data on its cells.

    Cell data: "volume_fraction" (κ), "cell_type" (0 covered, 1 cut, 2 regular), "wall_area"
    [m^2], "wall_normal" (3 components), "wall_sheets".  VTK cell ``n`` is cell
    (i, j, k) with ``n = i + nx * (j + ny * k)``.
    """
    pv = _pyvista()
    grid = cells.grid
    mesh = pv.RectilinearGrid(*(grid.node_coordinates(d) for d in range(3)))
    mesh.cell_data["volume_fraction"] = _fortran(cells.volume_fraction).astype(float)
    mesh.cell_data["cell_type"] = _fortran(cells.cell_type).astype(np.int8)
    mesh.cell_data["wall_area"] = _fortran(cells.wall_area).astype(float)
    mesh.cell_data["wall_normal"] = _fortran(cells.wall_normal).astype(float)
    mesh.cell_data["wall_sheets"] = _fortran(cells.wall_sheets).astype(np.int32)
    mesh.cell_data.active_scalars_name = "volume_fraction"
    return mesh


def geometry_to_pyvista(geom: Geometry):
    """The surface of ``geom`` as a `pyvista.PolyData` of its triangles.

    Cell data: "tag" (index into ``geom.tag_names``, which are kept as field data
    "tag_names") and "normal" (unit facet normal, out of the fluid).  Vertices are not merged:
    each triangle has its own three points, so the facets shade flat.
    """
    pv = _pyvista()
    tri = np.asarray(geom.triangles, dtype=float)
    n = tri.shape[0]
    faces = np.column_stack([np.full(n, 3, dtype=np.int64), np.arange(3 * n, dtype=np.int64).reshape(n, 3)])
    poly = pv.PolyData(tri.reshape(-1, 3), faces.ravel())
    poly.cell_data["tag"] = np.asarray(geom.facet_tag, dtype=np.int32)
    poly.cell_data["normal"] = np.asarray(geom.normals, dtype=float)
    if geom.tag_names:
        poly.field_data["tag_names"] = np.array(geom.tag_names)
    return poly


def _geometry_name(geom: Geometry) -> str:
    names = [p.name for p in geom.parts]
    return " + ".join(names) if names else "geometry"


def _slice_axis(cells: CutCells, slice_axis) -> int:
    """Axis index from None (smallest grid extent), 0/1/2 or "x"/"y"/"z"."""
    if slice_axis is None:
        extent = np.asarray(cells.grid.hi) - np.asarray(cells.grid.lo)
        return int(np.argmin(extent))
    if isinstance(slice_axis, str) and slice_axis.lower() in AXES:
        return AXES.index(slice_axis.lower())
    if slice_axis in (0, 1, 2):
        return int(slice_axis)
    raise ValueError(f"slice_axis must be None, 0, 1, 2, 'x', 'y' or 'z', not {slice_axis!r}")


def _layer_mesh(cells: CutCells, axis: int, layer: int):
    """The cell layer ``layer`` along ``axis`` as a flat RectilinearGrid at the layer's centre plane."""
    pv = _pyvista()
    grid = cells.grid
    coords = [grid.node_coordinates(d) for d in range(3)]
    centre = grid.cell_centers(axis)[layer]
    coords[axis] = np.array([centre])
    flat = pv.RectilinearGrid(*coords)
    index = [slice(None)] * 3
    index[axis] = slice(layer, layer + 1)
    flat.cell_data["volume_fraction"] = cells.volume_fraction[tuple(index)].ravel(order="F").astype(float)
    flat.cell_data["cell_type"] = cells.cell_type[tuple(index)].ravel(order="F").astype(np.int8)
    return flat, centre


def _scalar_bar(title: str) -> dict:
    """A vertical colour bar at the right edge of its subplot."""
    return dict(title=title, n_labels=6, fmt="%.1f", vertical=True, position_x=0.86, position_y=0.2,
                width=0.06, height=0.6, title_font_size=16, label_font_size=14, color="black")


def _set_bar_font(plotter, title: str, font_file: str | None) -> None:
    """Use a font with Greek letters for a scalar bar's title (pyvista's option does not reach it)."""
    if font_file is None or title not in plotter.scalar_bars:
        return
    bar = plotter.scalar_bars[title]
    for prop in (bar.GetTitleTextProperty(), bar.GetLabelTextProperty()):
        prop.SetFontFamily(4)  # VTK_FONT_FILE
        prop.SetFontFile(font_file)


def _cutaway(mesh, ids: np.ndarray, grid) -> np.ndarray:
    """``ids`` without the cells in the quarter of the box that faces the isometric camera (+x, +y)."""
    centres = mesh.cell_centers().points[ids]
    mid = 0.5 * (np.asarray(grid.lo) + np.asarray(grid.hi))
    front = (centres[:, 0] > mid[0]) & (centres[:, 1] > mid[1])
    return ids[~front]


def _fit_parallel_view(camera, centre: np.ndarray, normal_axis: int, up_axis: int, width: float, height: float,
                       aspect: float, box_frac=(0.80, 0.84), box_centre=(0.42, 0.47)) -> None:
    """Look along ``normal_axis`` at a ``width`` × ``height`` rectangle centred at ``centre``, placing it
    inside the fraction ``box_frac`` of the viewport (width, height) centred at ``box_centre``
    (viewport fractions from the lower left), so that the title and colour bar stay clear of it."""
    scale = max(height / (2 * box_frac[1]), width / (2 * box_frac[0] * aspect))  # half the visible height
    right_axis = 3 - normal_axis - up_axis
    focus = np.array(centre, dtype=float)
    focus[right_axis] += (0.5 - box_centre[0]) * 2 * scale * aspect
    focus[up_axis] += (0.5 - box_centre[1]) * 2 * scale
    direction = np.zeros(3)
    direction[normal_axis] = 1.0
    up = np.zeros(3)
    up[up_axis] = 1.0
    # put the camera on the side that makes the view right-handed (right × up points at the camera),
    # so the picture is never mirrored: +x, -y or +z side for a slice normal to x, y or z
    if np.dot(np.cross(np.eye(3)[right_axis], up), direction) < 0:
        direction = -direction
    camera.parallel_projection = True
    camera.focal_point = tuple(focus)
    camera.position = tuple(focus + direction * 10.0 * max(width, height))
    camera.up = tuple(up)
    camera.parallel_scale = scale
    camera.clipping_range = (1.0 * max(width, height), 20.0 * max(width, height))


def render_cut_cells(geom: Geometry, cells: CutCells, path, slice_axis=None, window_size=(1600, 800),
                     title: str | None = None, cutaway: bool = True) -> str:
    """Write a PNG picture of the cut cells of ``geom`` on ``cells.grid`` to ``path``.

    Left: the surface (semi-transparent, light grey) and the cut cells (0 < κ < 1) as boxes
    coloured by κ (viridis, 0..1) with grid lines, isometric view; covered and regular cells are
    not drawn.  With ``cutaway`` the cut cells in the quarter of the box facing the camera
    (x and y above the box centre) are left out, so that the far wall is seen from inside.
    Right: the layer of cells through the middle of the grid across ``slice_axis`` (default:
    the axis of the grid's smallest extent), seen along that axis: κ of every cell in the layer
    (covered dark, regular bright), grid lines, and the surface's intersection with the
    layer's centre plane in red.  The title names the geometry, the grid shape and the counts of
    regular, cut and covered cells.

    Parameters
    ----------
    geom, cells : the geometry and its `cut_cells` result
    path : output PNG file (its folder is created if missing)
    slice_axis : None, 0/1/2 or "x"/"y"/"z"
    window_size : picture size in pixels (width, height)
    title : override the first title line (default: the geometry's part names)
    cutaway : leave out the front quarter of the cut cells in the 3D view

    Returns the path written.
    """
    pv = _pyvista()
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    axis = _slice_axis(cells, slice_axis)
    font = _font_file()
    text_kw = dict(font_file=font) if font else {}
    grid = cells.grid
    nx, ny, nz = grid.shape
    lo, hi = np.asarray(grid.lo, dtype=float), np.asarray(grid.hi, dtype=float)
    counts = {name: int((cells.cell_type == t).sum()) for name, t in (("regular", REGULAR), ("cut", CUT),
                                                                     ("covered", COVERED))}
    heading = (f"{title or _geometry_name(geom)}: grid {nx}×{ny}×{nz}\n"
               f"{counts['regular']} regular, {counts['cut']} cut, {counts['covered']} covered cells")

    mesh = cells_to_pyvista(cells)
    surface = geometry_to_pyvista(geom)
    cut_ids = np.flatnonzero(mesh.cell_data["cell_type"] == CUT)
    shown = _cutaway(mesh, cut_ids, grid) if cutaway else cut_ids
    width_px, height_px = (int(v) for v in window_size)

    with pv.vtk_verbosity("error"):  # keep VTK's "no X server, falling back" notice off the console
        pl = pv.Plotter(off_screen=True, shape=(1, 2), window_size=(width_px, height_px),
                        border=True, border_color="lightgrey")
        pl.set_background("white")
        # super-sampling: MSAA leaves faint diagonal seams across the flat slice cells
        pl.enable_anti_aliasing("ssaa", all_renderers=True)

        # --- left: surface + cut cells, isometric -------------------------------------------
        pl.subplot(0, 0)
        bar3d = "volume fraction κ"
        if len(shown):
            boxes = mesh.extract_cells(shown)
            pl.add_mesh(boxes, scalars="volume_fraction", cmap=KAPPA_CMAP, clim=(0.0, 1.0), show_edges=True,
                        edge_color="#303030", line_width=1, scalar_bar_args=_scalar_bar(bar3d))
            _set_bar_font(pl, bar3d, font)
        pl.add_mesh(surface, color=SURFACE_COLOR, opacity=0.35, smooth_shading=False, show_edges=False)
        pl.add_mesh(mesh.outline(), color="black", line_width=2)
        what = "cut cells (0 < κ < 1)" + (", front quarter cut away" if cutaway and len(shown) < len(cut_ids) else "")
        pl.add_text(heading + "\n" + what, position="upper_left", font_size=11, color="black", **text_kw)
        pl.add_axes(color="black")
        pl.view_isometric()
        pl.reset_camera()

        # --- right: one layer of cells seen along the slice normal --------------------------
        pl.subplot(0, 1)
        layer = grid.shape[axis] // 2
        flat, centre = _layer_mesh(cells, axis, layer)
        bar2d = "κ in the slice"
        pl.add_mesh(flat, scalars="volume_fraction", cmap=KAPPA_CMAP, clim=(0.0, 1.0), show_edges=True,
                    edge_color="#808080", line_width=2, lighting=False, scalar_bar_args=_scalar_bar(bar2d))
        _set_bar_font(pl, bar2d, font)
        normal = np.zeros(3)
        normal[axis] = 1.0
        origin = 0.5 * (lo + hi)
        origin[axis] = centre
        line = surface.slice(normal=normal, origin=origin)
        up_axis = 2 if axis != 2 else 1
        right_axis = 3 - axis - up_axis
        index_name = "ijk"[axis]
        pl.add_text(f"slice {AXES[axis]} = {centre:.4g} m (cell layer {index_name} = {layer} of {grid.shape[axis]})\n"
                    f"κ of every cell, grid lines; red: the surface in this plane",
                    position="upper_left", font_size=11, color="black", **text_kw)
        pl.add_axes(color="black", viewport=(0.84, 0.0, 1.0, 0.16))  # below the colour bar, clear of the slice
        aspect = (width_px / 2) / height_px
        _fit_parallel_view(pl.camera, origin, axis, up_axis, hi[right_axis] - lo[right_axis],
                           hi[up_axis] - lo[up_axis], aspect)
        if line.n_points:
            # lift the line towards the camera so the cell faces do not hide it (invisible in parallel view)
            towards = np.asarray(pl.camera.position) - np.asarray(pl.camera.focal_point)
            towards /= np.linalg.norm(towards)
            line.points = line.points + towards * 0.25 * grid.spacing[axis]
            # draw it as a tube 4 pixels wide: wide GL lines made of sub-pixel segments (e.g. at the
            # centre of a triangle fan) render with gaps
            pixel = 2.0 * pl.camera.parallel_scale / height_px
            line = line.clean(tolerance=0.25 * pixel, absolute=True, lines_to_points=False).strip()
            pl.add_mesh(line.tube(radius=2.0 * pixel, n_sides=8, capping=True), color=SLICE_LINE_COLOR,
                        lighting=False)

        pl.screenshot(path)
        pl.close()
    return path
