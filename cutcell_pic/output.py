"""Output of a run: a VTK time series for ParaView, a picture for a person, and the pressure-drop plot.

`VTKSeries` writes, per output time, the grid with the gas and solids fields (``grid_NNNNN.vtr``,
a VTK XML RectilinearGrid) and the parcels (``parcels_NNNNN.vtp``, VTK XML PolyData of vertices),
and keeps an index ``series.pvd`` (a VTK Collection) that ParaView opens as one time series.  The
index is rewritten after every write, so a run that stops half way still leaves a valid series
of what it wrote.

`snapshot_png` renders one off-screen picture (pyvista): the middle cell layer of the grid across
its thinnest axis, coloured by ε_s (or gas speed), covered cells grey, the parcels as points, seen
with gravity pointing down.  `plot_pressure_drop` plots the bed's pressure drop against time
(matplotlib, Agg) next to the bed weight per area, which a fluidized bed's pressure drop should
reach.  `read_series` lists the (time, file) entries of an index.

Cell arrays of the library are (nx, ny, nz) in C order; VTK numbers cells with x fastest, so they
are flattened with `visual._fortran` (VTK cell ``n = i + nx * (j + ny * k)`` is cell (i, j, k)).
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET

import numpy as np

from .cutcell import CutCells
from .visual import (_font_file, _fortran, _pyvista, _scalar_bar, _set_bar_font, _slice_axis, cells_to_pyvista)
from .walls import PARCEL_ACTIVE

__all__ = ["VTKSeries", "snapshot_png", "plot_pressure_drop", "read_series", "cell_centred_velocity", "second_half_mean", "time_average"]

PVD_NAME = "series.pvd"
GRID_PART, PARCEL_PART = 0, 1
SOLIDS_CLIM = (0.0, 0.65)  # close packing is ε_s ≈ 0.64: the full range of a bed
SOLIDS_CMAP = "viridis"
SPEED_CMAP = "viridis"
COVERED_COLOR = "#9a9a9a"
MAX_DRAWN_PARCELS = 200_000
SLAB_RATIO = 0.25  # a grid whose thinnest extent is at most this share of the next one is a slab
PARCEL_COVER = 0.3  # share of the parcels' cells that their dots may cover
MIN_POINT_PX, MAX_POINT_PX = 2.0, 6.0
BOX_FRAC, BOX_CENTRE = (0.78, 0.82), (0.44, 0.46)  # where the slice sits in the picture (viewport shares)
GRID_KEEP = ("volume_fraction", "cell_type")  # the cut-cell arrays repeated in every grid file


# ----------------------------------------------------------------------------------------- fields
def cell_centred_velocity(cells: CutCells, u) -> np.ndarray:
    """(nx, ny, nz, 3) gas velocity at the cell centres: per component the mean of the cell's two faces
    normal to it (MAC staggering: u[d] has the shape of the grid plus one along d); zero in covered cells."""
    shape = tuple(cells.grid.shape)
    out = np.zeros(shape + (3,))
    for d in range(3):
        ud = np.asarray(u[d], dtype=float)
        want = tuple(n + (a == d) for a, n in enumerate(shape))
        if ud.shape != want:
            raise ValueError(f"gas velocity component {'xyz'[d]} has shape {ud.shape}; the grid {shape} needs {want} "
                             f"(one more face than cells along {'xyz'[d]})")
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[d] = slice(0, -1)
        hi[d] = slice(1, None)
        out[..., d] = 0.5 * (ud[tuple(lo)] + ud[tuple(hi)])
    out[cells.volume_fraction <= 0] = 0.0
    return out


def _cell_array(name: str, a, shape) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.shape != tuple(shape):
        raise ValueError(f"{name} has shape {a.shape}; the grid needs one value per cell, {tuple(shape)}")
    return a


def _solids_fraction(cells: CutCells, gas_state, eps_s) -> np.ndarray:
    """ε_s as given; without it 1 − ε_g of the gas state (which the coupling sets to clip(1 − ε_s))."""
    shape = cells.grid.shape
    if eps_s is not None:
        return _cell_array("eps_s", eps_s, shape)
    return np.clip(1.0 - _cell_array("gas_state.eps_g", gas_state.eps_g, shape), 0.0, 1.0)


def _active_parcels(parcels):
    """Positions, velocities, diameters, weights of the parcels still in the domain (status active)."""
    keep = np.asarray(parcels.status) == PARCEL_ACTIVE
    return (np.asarray(parcels.position, dtype=float)[keep], np.asarray(parcels.velocity, dtype=float)[keep],
            np.asarray(parcels.diameter, dtype=float)[keep], np.asarray(parcels.weight, dtype=float)[keep])


def _parcels_polydata(parcels):
    """The active parcels as vertices with point data velocity (3), diameter [m], weight [-].

    pyvista refuses zero-length arrays, so an empty set is built in VTK directly: the file then still
    carries the three (empty) arrays and ParaView sees the same arrays at every time."""
    pv = _pyvista()
    x, v, d, w = _active_parcels(parcels)
    if len(x) == 0:
        from vtkmodules.vtkCommonCore import vtkDoubleArray, vtkPoints
        from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData

        poly = vtkPolyData()
        points = vtkPoints()
        points.SetDataTypeToDouble()
        poly.SetPoints(points)
        poly.SetVerts(vtkCellArray())
        for name, comps in (("velocity", 3), ("diameter", 1), ("weight", 1)):
            arr = vtkDoubleArray()
            arr.SetName(name)
            arr.SetNumberOfComponents(comps)
            poly.GetPointData().AddArray(arr)
        return pv.wrap(poly)
    poly = pv.PolyData(x)  # one vertex cell per point, so ParaView draws them without a glyph filter
    poly.point_data["velocity"] = v
    poly.point_data["diameter"] = d
    poly.point_data["weight"] = w
    return poly


# ----------------------------------------------------------------------------------------- series
def _format_time(t: float) -> str:
    return repr(float(t))  # shortest string that reads back to the same double


def _write_pvd(path: str, entries) -> None:
    """Write the Collection index atomically (temporary file, then rename): a reader never sees half a file."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             '  <Collection>']
    for time, part, name in entries:
        lines.append(f'    <DataSet timestep="{_format_time(time)}" group="" part="{part}" file="{name}"/>')
    lines += ['  </Collection>', '</VTKFile>', '']
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write("\n".join(lines))
    os.replace(tmp, path)


class VTKSeries:
    """Writes a ParaView-readable time series into directory ``out_dir``.

    Per call of `write` (output index n = 0, 1, 2, ...):

    * ``grid_{n:05d}.vtr``: the grid as a RectilinearGrid with cell data
      "volume_fraction" (κ, so covered cells can be thresholded away), "cell_type" (0 covered, 1 cut,
      2 regular), "solids_fraction" (ε_s), "gas_fraction" (ε_g of the gas state), "gas_velocity"
      (3 components at the cell centre: per component the mean of its two face values, zero in covered
      cells, see `cell_centred_velocity`) and "pressure" (p [Pa]); field data "TimeValue" (the time).
      Arrays are float64, zlib-compressed.  Without ``eps_s`` the solids fraction written is
      1 − ε_g of the gas state (equal to ε_s wherever ε_g was not clipped at its minimum).
    * ``parcels_{n:05d}.vtp`` when ``parcels`` are given: the active parcels as vertices with point
      data "velocity" (3), "diameter" [m] and "weight" (real particles per parcel); an empty file
      (no points, the same arrays) when none are active, so every time has both parts.
    * ``series.pvd``: the index, a VTK Collection with one DataSet entry per file
      (timestep = the time, part = 0 for the grid, 1 for the parcels, file names relative to
      ``out_dir``), rewritten (atomically) after every write, and once, empty, when the series is
      created, so a run stopped half way leaves a valid index of what it wrote.

    A new series replaces the index in ``out_dir`` but not older data files: files of an earlier,
    longer run stay on disk, unreferenced.  Times must increase from one write to the next.
    """

    def __init__(self, out_dir, cells: CutCells):
        self.out_dir = os.fspath(out_dir)
        os.makedirs(self.out_dir, exist_ok=True)
        self.cells = cells
        self.pvd_path = os.path.join(self.out_dir, PVD_NAME)
        base = cells_to_pyvista(cells)
        for name in list(base.cell_data.keys()):
            if name not in GRID_KEEP:  # the wall data does not change: not repeated in every file
                base.cell_data.remove(name)
        self._base = base
        self.entries: list[tuple[float, int, str]] = []
        self.index = 0
        _write_pvd(self.pvd_path, self.entries)

    @property
    def times(self) -> list[float]:
        """The times written so far, one per output index."""
        return [t for t, part, _ in self.entries if part == GRID_PART]

    def write(self, time, gas_state, eps_s=None, parcels=None) -> list[str]:
        """Write the fields at ``time`` [s] (the grid file, and the parcels file when ``parcels`` is not None)
        and rewrite the index.  Returns the paths of the data files written (the index is `pvd_path`)."""
        time = float(time)
        if not math.isfinite(time):
            raise ValueError(f"output time must be finite, not {time}")
        if self.entries and time <= self.entries[-1][0]:
            raise ValueError(f"output time {time!r} s does not follow the last one written, "
                             f"{self.entries[-1][0]!r} s: a time series needs increasing times")
        cells = self.cells
        shape = cells.grid.shape
        velocity = cell_centred_velocity(cells, gas_state.u)
        mesh = self._base.copy(deep=True)
        mesh.cell_data["solids_fraction"] = _fortran(_solids_fraction(cells, gas_state, eps_s))
        mesh.cell_data["gas_fraction"] = _fortran(_cell_array("gas_state.eps_g", gas_state.eps_g, shape))
        mesh.cell_data["gas_velocity"] = _fortran(velocity)
        mesh.cell_data["pressure"] = _fortran(_cell_array("gas_state.p", gas_state.p, shape))
        mesh.cell_data.active_scalars_name = "solids_fraction"
        mesh.field_data["TimeValue"] = np.array([time])

        n = self.index
        written, entries = [], []
        name = f"grid_{n:05d}.vtr"
        path = os.path.join(self.out_dir, name)
        mesh.save(path)
        written.append(path)
        entries.append((time, GRID_PART, name))
        if parcels is not None:
            poly = _parcels_polydata(parcels)
            poly.field_data["TimeValue"] = np.array([time])
            name = f"parcels_{n:05d}.vtp"
            path = os.path.join(self.out_dir, name)
            poly.save(path)
            written.append(path)
            entries.append((time, PARCEL_PART, name))
        # the index names only files that are complete on disk
        self.entries.extend(entries)
        self.index += 1
        _write_pvd(self.pvd_path, self.entries)
        return written


def read_series(pvd_path) -> list[tuple[float, str]]:
    """The (time, file path) entries of a .pvd index, in file order; relative names are resolved against the
    index's folder."""
    pvd_path = os.fspath(pvd_path)
    root = ET.parse(pvd_path).getroot()
    folder = os.path.dirname(os.path.abspath(pvd_path))
    out = []
    for ds in root.iter("DataSet"):
        name = ds.get("file")
        if name is None:
            raise ValueError(f"{pvd_path}: a DataSet entry without a file attribute")
        path = name if os.path.isabs(name) else os.path.normpath(os.path.join(folder, name))
        out.append((float(ds.get("timestep", "0")), path))
    return out


# ----------------------------------------------------------------------------------------- picture
def _up_axis(normal_axis: int, gravity) -> tuple[int, float]:
    """The in-plane grid axis closest to −gravity, and its sign; a default where gravity has no in-plane part."""
    up = -np.asarray(gravity, dtype=float).ravel()
    in_plane = [a for a in range(3) if a != normal_axis]
    comps = [abs(up[a]) for a in in_plane]
    if max(comps) <= 1e-12 * max(1.0, np.abs(up).max()):
        return (2 if normal_axis != 2 else 1), 1.0
    axis = in_plane[int(np.argmax(comps))]
    return axis, float(np.sign(up[axis]))


def _view_scale(width, height, aspect, box_frac=BOX_FRAC) -> float:
    """Half the visible height [m] that fits a ``width`` × ``height`` rectangle into ``box_frac`` of the view."""
    return max(height / (2 * box_frac[1]), width / (2 * box_frac[0] * aspect))


def _fit_view(camera, centre, normal_axis, up_axis, up_sign, width, height, aspect,
              box_frac=BOX_FRAC, box_centre=BOX_CENTRE) -> np.ndarray:
    """Parallel view along ``normal_axis`` of a ``width`` (along the right axis) × ``height`` (along up)
    rectangle centred at ``centre``, with up = ``up_sign`` · e_up, fitted into the share ``box_frac``
    of the viewport centred at ``box_centre`` (room for the title above and the colour bar right).
    Returns the unit vector from the focal point towards the camera."""
    scale = _view_scale(width, height, aspect, box_frac)
    right_axis = 3 - normal_axis - up_axis
    up = np.zeros(3)
    up[up_axis] = up_sign
    right = np.zeros(3)
    right[right_axis] = 1.0
    towards = np.cross(right, up)  # camera side for which the right axis points to the right: no mirror image
    size = max(width, height)
    focus = np.asarray(centre, dtype=float).copy()
    focus += (0.5 - box_centre[0]) * 2 * scale * aspect * right + (0.5 - box_centre[1]) * 2 * scale * up
    camera.parallel_projection = True
    camera.focal_point = tuple(focus)
    camera.position = tuple(focus + towards * 10.0 * size)
    camera.up = tuple(up)
    camera.parallel_scale = scale
    camera.clipping_range = (1.0 * size, 20.0 * size)
    return towards


def _layer(cells: CutCells, axis: int):
    """The middle cell layer across ``axis``: flat RectilinearGrid at its centre plane, index, centre, slicer."""
    pv = _pyvista()
    grid = cells.grid
    layer = grid.shape[axis] // 2
    coords = [grid.node_coordinates(d) for d in range(3)]
    centre = float(grid.cell_centers(axis)[layer])
    coords[axis] = np.array([centre])
    index = [slice(None)] * 3
    index[axis] = slice(layer, layer + 1)
    return pv.RectilinearGrid(*coords), layer, centre, tuple(index)


def _drawn_parcels(parcels, cells, axis, right_axis, up_axis, layer_centre, slab, px_per_m):
    """The parcels to draw, their dot size [px] and how many there were to draw.

    Those to draw are all active parcels in a slab, else the ones inside the middle layer.  The dot
    size and the number drawn are set so that the dots cover at most `PARCEL_COVER` of the picture
    area of the cells holding parcels (dots of `MIN_POINT_PX` … `MAX_POINT_PX` pixels, at most
    `MAX_DRAWN_PARCELS`): in a dense bed the ε_s colour then still shows between them.  Where fewer
    are drawn than there are, they are a seeded random subset, so the same parcels give the same picture."""
    x = _active_parcels(parcels)[0]
    grid = cells.grid
    if not slab and len(x):
        x = x[np.abs(x[:, axis] - layer_centre) <= 0.5 * grid.spacing[axis]]
    n_in = len(x)
    if n_in == 0:
        return x, 0, MAX_POINT_PX
    lo, h, shape = np.asarray(grid.lo), np.asarray(grid.spacing), grid.shape
    ir = np.clip(((x[:, right_axis] - lo[right_axis]) / h[right_axis]).astype(np.int64), 0, shape[right_axis] - 1)
    iu = np.clip(((x[:, up_axis] - lo[up_axis]) / h[up_axis]).astype(np.int64), 0, shape[up_axis] - 1)
    occupied = np.unique(ir * shape[up_axis] + iu).size
    area_px = occupied * h[right_axis] * h[up_axis] * px_per_m ** 2
    size = float(np.clip(math.sqrt(PARCEL_COVER * area_px / n_in), MIN_POINT_PX, MAX_POINT_PX))
    limit = int(min(MAX_DRAWN_PARCELS, max(1.0, PARCEL_COVER * area_px / size ** 2)))
    if n_in > limit:
        x = x[np.sort(np.random.default_rng(0).choice(n_in, limit, replace=False))]
    return x, n_in, size


def snapshot_png(path, cells: CutCells, gas_state, eps_s=None, parcels=None, title="", gravity=(0, 0, -9.81),
                 window_size=(1200, 900)) -> str:
    """Write an off-screen pyvista PNG of one moment of the run to ``path``; returns the path.

    What is drawn: the middle cell layer across the grid's smallest-extent axis (for a 2-D slab, the
    slab's middle layer), each cell coloured by ε_s (viridis, 0 … 0.65) when ``eps_s`` is given,
    else by the gas speed |u| at the cell centre (viridis, 0 … its maximum); covered cells (κ = 0)
    grey; grid lines when the layer has at most 40 cells a side.  The parcels are drawn on top as
    plain black dots: in a slab (thinnest extent ≤ a quarter of the next one) all of them,
    projected onto the layer, otherwise those inside the middle layer; at most 200 000, and fewer
    where so many would hide the colour (dots cover at most ~30 % of the cells holding parcels; a
    seeded random subset, see `_drawn_parcels`).  The camera looks along the layer's normal (parallel
    projection) with "up" the in-plane grid axis nearest −``gravity``, so a bed stands upright.  The
    title is ``title`` above a line with the time, the layer, the colouring and the parcel counts
    (how many there are and how many are drawn).
    """
    pv = _pyvista()
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    font = _font_file()
    text_kw = dict(font_file=font) if font else {}
    grid = cells.grid
    shape = grid.shape
    lo, hi = np.asarray(grid.lo, dtype=float), np.asarray(grid.hi, dtype=float)
    extent = hi - lo
    axis = _slice_axis(cells, None)
    up_axis, up_sign = _up_axis(axis, gravity)
    right_axis = 3 - axis - up_axis
    slab = extent[axis] <= SLAB_RATIO * min(extent[right_axis], extent[up_axis])

    flat, layer, centre, index = _layer(cells, axis)
    covered = (cells.volume_fraction[index] <= 0).ravel(order="F")
    if eps_s is not None:
        values = _cell_array("eps_s", eps_s, shape)[index].ravel(order="F")
        bar_title, clim, what = "solids fraction ε_s", SOLIDS_CLIM, "colour: ε_s"
    else:
        speed = np.linalg.norm(cell_centred_velocity(cells, gas_state.u), axis=-1)
        values = speed[index].ravel(order="F")
        top = float(values[~covered].max()) if (~covered).any() else 0.0
        bar_title, clim, what = "gas speed [m/s]", (0.0, top if top > 0 else 1.0), "colour: gas speed"
    flat.cell_data["shown"] = np.where(covered, np.nan, values)

    width_px, height_px = (int(v) for v in window_size)
    aspect = width_px / height_px
    origin = 0.5 * (lo + hi)
    origin[axis] = centre
    scale = _view_scale(extent[right_axis], extent[up_axis], aspect)
    px_per_m = height_px / (2.0 * scale)

    info = []
    t = getattr(gas_state, "time", None)
    if t is not None:
        info.append(f"t = {float(t):.4g} s")
    where = f"layer {'ijk'[axis]} = {layer} of {shape[axis]}" + (", slab" if slab else "")
    info.append(f"{'xyz'[axis]} = {centre:.4g} m ({where})")
    info.append(what + ", grey: covered")
    drawn = None
    if parcels is not None:
        drawn = _drawn_parcels(parcels, cells, axis, right_axis, up_axis, centre, slab, px_per_m)
        n_active = int(np.count_nonzero(np.asarray(parcels.status) == PARCEL_ACTIVE))
        n_drawn, n_in = len(drawn[0]), drawn[1]
        line = f"{n_active:,} parcels" + ("" if slab else f", {n_in:,} in the layer")
        if n_in:
            line += " (all drawn)" if n_drawn == n_in else f" ({n_drawn:,} drawn)"
        info.append(line)
    heading = (title + "\n" if title else "") + ", ".join(info)

    with pv.vtk_verbosity("error"):  # keep VTK's "no X server, falling back" notice off the console
        pl = pv.Plotter(off_screen=True, window_size=(width_px, height_px))
        pl.set_background("white")
        # no anti-aliasing: the cells and grid lines are axis-aligned, and SSAA would shrink the point sprites
        edges = max(shape[up_axis], shape[right_axis]) <= 40
        bar = _scalar_bar(bar_title)
        bar["fmt"] = "%.2f"
        pl.add_mesh(flat, scalars="shown", cmap=SOLIDS_CMAP if eps_s is not None else SPEED_CMAP, clim=clim,
                    nan_color=COVERED_COLOR, lighting=False, scalar_bar_args=bar)
        _set_bar_font(pl, bar_title, font)
        towards = _fit_view(pl.camera, origin, axis, up_axis, up_sign, extent[right_axis], extent[up_axis], aspect)
        lift = towards * 0.25 * grid.spacing[axis]  # towards the camera, so that the cells never hide it
        if edges:  # as lines of their own: show_edges leaves faint seams along the quads' diagonals
            lines = flat.extract_all_edges()
            lines.points = lines.points + 0.5 * lift
            pl.add_mesh(lines, color="#606060", line_width=1, lighting=False)
        if drawn is not None and len(drawn[0]):
            pts = drawn[0].copy()
            pts[:, axis] = centre  # onto the layer plane (in a slab: the whole depth seen at once)
            pts += lift
            pl.add_mesh(pv.PolyData(pts), color="black", point_size=drawn[2], render_points_as_spheres=True,
                        lighting=False)
        pl.add_text(heading, position="upper_left", font_size=12, color="black", **text_kw)
        pl.add_axes(color="black", viewport=(0.84, 0.0, 1.0, 0.16))
        pl.screenshot(path)
        pl.close()
    return path


# ----------------------------------------------------------------------------------------- plot
def _finite_sorted(times, values, *more):
    """(t, values, *more) at the samples where all are finite, in time order."""
    t = np.asarray(times, dtype=float).ravel()
    series = [np.asarray(a, dtype=float).ravel() for a in (values, *more)]
    if any(a.shape != t.shape for a in series):
        raise ValueError(f"times ({t.size}) and pressure_drop ({series[0].size}) need one value each per output")
    ok = np.isfinite(t) & np.logical_and.reduce([np.isfinite(a) for a in series])
    if not ok.any():
        raise ValueError("no finite (time, pressure drop) pair to plot")
    order = np.argsort(t[ok], kind="stable")
    return (t[ok][order], *(a[ok][order] for a in series))


def _running_mean(t, values, steps, span: float) -> np.ndarray:
    """The time average over [t − span, t] (or from the first step's start) at each sample of a per-step
    series: ``values[k]`` holds over its step (t_k − steps_k, t_k], ``t`` sorted.  Exact for such a
    series, as the monitors' impulses over Δt are: a short step's large value weighs by its length."""
    t, v, steps = (np.asarray(a, dtype=float) for a in (t, values, steps))
    ends = np.concatenate([[t[0] - steps[0]], t])
    integral = np.concatenate([[0.0], np.cumsum(v * steps)])
    start = np.maximum(t - span, ends[0])
    return (integral[1:] - np.interp(start, ends, integral)) / (t - start)


def second_half_mean(times, values) -> tuple[float, float]:
    """(t_half, mean): the time average of ``values`` over the second half of the run, t ≥ t_half = (t_0 + t_end)/2.

    Trapezoidal in time over the samples at t ≥ t_half, so uneven output intervals weigh right; the plain mean
    where those samples span no time (a single one).  Non-finite pairs are left out."""
    t, v = _finite_sorted(times, values)
    t_half = 0.5 * (t[0] + t[-1])
    late = t >= t_half
    tl, vl = t[late], v[late]
    if tl[-1] > tl[0]:
        return float(t_half), float(np.sum(0.5 * (vl[1:] + vl[:-1]) * np.diff(tl)) / (tl[-1] - tl[0]))
    return float(t_half), float(vl.mean())


def time_average(times, values, weights, window_factor: float = 5.0) -> tuple[float, float | None, float | None]:
    """(mean, standard error, correlation time [s]) of a run's time series ``values``, sampled at ``times``.

    The mean is weighted by ``weights`` (the steps' Δt).  The samples are correlated in time, so σ/√N would
    understate the error of their mean; with the series resampled onto N even times Δt apart, its
    normalized autocorrelation ρ_k and the integrated autocorrelation time τ = 1 + 2 Σ_{k=1..M} ρ_k (in samples),
    SE² = σ² τ / N, the window M being the least with M ≥ c τ (c = ``window_factor``; Sokal's automatic
    windowing: Madras & Sokal, J. Stat. Phys. 50, 1988; Sokal, *Monte Carlo methods in statistical mechanics*,
    1997, §3).  τ is kept at least one sample.  A strictly periodic series it overstates (its whole periods
    cancel beyond the window), never understates.  On the Kuipers jet's 1.5 s windows the root-mean-square
    estimate over ten seeds, 0.042 of the bed weight, matched the seeds' spread, 0.039 (batch means of ten
    batches: 0.053).  The standard error and correlation time are None for fewer than two samples, a zero
    time span, or where no window closes (the run is shorter than c τ)."""
    t = np.asarray(times, dtype=float).ravel()
    v = np.asarray(values, dtype=float).ravel()
    w = np.asarray(weights, dtype=float).ravel()
    if not (t.shape == v.shape == w.shape) or t.size == 0:
        raise ValueError(f"times ({t.size}), values ({v.size}) and weights ({w.size}) need one value each, at least one")
    mean = float(np.average(v, weights=w))
    n = t.size
    if n < 2 or t.max() <= t.min():
        return mean, None, None
    order = np.argsort(t, kind="stable")
    even = np.linspace(t[order][0], t[order][-1], n)
    x = np.interp(even, t[order], v[order])
    x = x - x.mean()
    variance = float(np.mean(x * x))
    if variance == 0.0:
        return mean, 0.0, float(even[1] - even[0])
    spectrum = np.fft.rfft(x, 2 * n)
    rho = np.fft.irfft(spectrum * np.conj(spectrum), 2 * n)[:n] / (n * variance)
    tau = 1.0 + 2.0 * np.cumsum(rho[1:])
    closed = np.arange(1, n) >= window_factor * tau
    if not closed.any():
        return mean, None, None
    tau_int = max(float(tau[np.argmax(closed)]), 1.0)
    return mean, float(np.sqrt(variance * tau_int / n)), tau_int * float(even[1] - even[0])


def plot_pressure_drop(path, times, pressure_drop, bed_weight_per_area=None, title="", carried=None,
                       steps=None) -> str:
    """Write a PNG (matplotlib, Agg) of the pressure drop [Pa] against time [s] to ``path``; returns the path.

    Drawn: the pressure drop as a line; a dashed horizontal line at ``bed_weight_per_area`` [Pa]
    (the pressure drop of a fully fluidized bed: its weight less buoyancy, per bed cross-section);
    the time average over the second half of the run (t ≥ (t_0 + t_end)/2, trapezoidal in time, so
    uneven output intervals weigh right) as a dotted line over that half, with its value (and its
    ratio to the bed weight) in the legend.  With ``carried`` and ``steps`` (per sample, the weight per
    area [Pa] the solid-stress model and the walls carried over the step ending there, the monitors'
    ``stress_support`` + ``wall_support``, and that step's length Δt) also the pressure drop plus it,
    as a running time average over the last 2 % of the run (per step it jumps with each rebound):
    where that line stays on the bed weight and Δp does not, the model, not the gas, holds the rest.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    t, dp = _finite_sorted(times, pressure_drop)
    t_half, mean = second_half_mean(t, dp)
    late = t >= t_half
    tl = t[late]

    fig = Figure(figsize=(8, 5), dpi=150)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(t, dp, color="tab:blue", lw=1.5, marker="o" if t.size <= 30 else None, ms=3, label="pressure drop")
    if carried is not None:
        if steps is None:
            raise ValueError("carried needs steps: the length of the step each sample closes")
        tc, total, dt = _finite_sorted(times, np.add(pressure_drop, carried), steps)
        ax.plot(tc, _running_mean(tc, total, dt, 0.02 * (tc[-1] - tc[0] + dt[0])), color="tab:gray",
                lw=1.0, label="Δp + solid-stress model + walls (running mean)")
    label = f"mean over t ≥ {t_half:.3g} s: {mean:.4g} Pa"
    if bed_weight_per_area is not None:
        w = float(bed_weight_per_area)
        ax.axhline(w, color="black", ls="--", lw=1.2, label=f"bed weight per area: {w:.4g} Pa")
        if w != 0:
            label += f" ({mean / w:.1%} of the bed weight)"
    ax.hlines(mean, tl[0], tl[-1], colors="tab:red", linestyles=":", lw=2.0, label=label)
    ax.axvspan(t_half, t[-1], color="tab:red", alpha=0.06, lw=0)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("pressure drop Δp [Pa]")
    ax.set_title(title or "bed pressure drop")
    ymax = max(float(dp.max()), mean, float(bed_weight_per_area) if bed_weight_per_area is not None else 0.0)
    ymin = min(float(dp.min()), 0.0)
    pad = 0.08 * (ymax - ymin if ymax > ymin else 1.0)
    ax.set_ylim(ymin - (pad if ymin < 0 else 0.0), ymax + 2.5 * pad)
    if t[-1] > t[0]:
        ax.set_xlim(t[0], t[-1])
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize=9, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path)
    return path
