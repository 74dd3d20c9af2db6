"""Loading closed triangle surfaces (STL/OBJ/PLY, gmsh CAD, meshio meshes) into a `Geometry`.

A `Geometry` is a triangle soup oriented so that every facet normal points **out of the fluid**
(into the wall).  A vessel (``fluid="inside"``) keeps its outward normals; an obstacle
(``fluid="outside"``) has them flipped.  Vessels and obstacles combine with ``+``: the fluid is
the inside of the vessels minus the obstacles, which is what the divergence-theorem sums of the
cut-cell step compute when the bodies do not overlap.

Within one file, bodies nested inside one another are told apart by how deeply they are
nested: a body inside an odd number of others is a cavity (a void in a solid, or an obstacle
inside the vessel) and is oriented the other way round, so that one file can hold a hollow
shell or a vessel with its internals.
"""

from __future__ import annotations

import numbers
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import GeometryError
from .raycast import indicator_on_lines, line_crossings

TRIMESH_FORMATS = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf")
GMSH_FORMATS = (".geo", ".step", ".stp", ".brep", ".iges", ".igs")
MESHIO_FORMATS = (".msh", ".vtu", ".vtk", ".xdmf", ".med", ".inp")
SUPPORTED_FORMATS = TRIMESH_FORMATS + GMSH_FORMATS + MESHIO_FORMATS

# Vertices closer than this fraction of the model's largest bounding-box side are one vertex.
# Relative, so that a model in any units (or scaled to nanometres) merges the same way; far
# above float32 round-off of a shared corner written twice, far below any real feature.
MERGE_TOLERANCE = 1e-10

# Faces of the linear meshio (VTK-ordered) volume cells, each wound outward: (triangles, quads).
VOLUME_CELL_FACES = {
    "tetra": ([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]], []),
    "pyramid": ([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], [[0, 3, 2, 1]]),
    "wedge": ([[0, 1, 2], [3, 5, 4]], [[0, 3, 4, 1], [1, 4, 5, 2], [2, 5, 3, 0]]),
    "hexahedron": ([], [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]),
}
VOLUME_CELL_PREFIXES = ("tetra", "pyramid", "wedge", "hexahedron", "polyhedron")
SURFACE_CELL_PREFIXES = ("triangle", "quad", "polygon")


@dataclass(frozen=True)
class Part:
    """One closed body of a geometry: its name, which side is fluid, and its facet range."""

    name: str
    fluid: str
    facets: slice


@dataclass(frozen=True)
class Geometry:
    """Closed, consistently oriented triangle surfaces, normals pointing out of the fluid.

    Attributes
    ----------
    triangles : (F, 3, 3) float64 vertex coordinates [m]
    normals : (F, 3) unit facet normals (out of the fluid)
    facet_vertices : (F, 3) int64 index of each corner in a vertex numbering shared by all
        facets (coincident corners were merged and carry one index; `combine` keeps the
        numberings of its parts apart).  Facets that share an index touch there, which is how
        the cut-cell step tells one wall sheet from two.
    facet_tag : (F,) int32 index into ``tag_names`` (gmsh physical groups, or the part name)
    tag_names : names of the tags
    parts : the bodies this geometry was combined from
    fluid_at_infinity : 1.0 when there is no vessel (fluid surrounds the obstacles), else 0.0
    """

    triangles: np.ndarray
    normals: np.ndarray
    facet_vertices: np.ndarray
    facet_tag: np.ndarray
    tag_names: tuple[str, ...]
    parts: tuple[Part, ...]
    fluid_at_infinity: float = field(default=0.0)

    @property
    def n_facets(self) -> int:
        return int(self.triangles.shape[0])

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) array: lowest and highest vertex coordinates."""
        pts = self.triangles.reshape(-1, 3)
        return np.stack([pts.min(axis=0), pts.max(axis=0)])

    @property
    def facet_areas(self) -> np.ndarray:
        t = self.triangles
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)

    @property
    def area(self) -> float:
        return float(self.facet_areas.sum())

    @property
    def enclosed_fluid_volume(self) -> float:
        """Fluid volume bounded by the surfaces (divergence theorem, ∫ x·n dA / 3).

        For obstacles alone (fluid at infinity) this is minus the obstacles' volume.  Summed
        about the centre of the bounding box (the same for closed surfaces), so that a model far
        from the origin keeps its digits.
        """
        t = self.triangles - self.bounds.mean(axis=0)
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    def transformed(self, matrix: np.ndarray) -> "Geometry":
        """The geometry moved by a 4x4 homogeneous transform: rotation, translation, uniform scale.

        A shear or a different scale per axis is refused: it is almost always a wrong matrix
        (transposed, or per-axis units), and it would stretch the surface mesh unevenly.
        A mirror is refused because it would turn the normals into the fluid.
        """
        matrix = np.asarray(matrix, dtype=float)
        if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
            raise GeometryError(f"transform must be a finite 4x4 homogeneous matrix, not shape {matrix.shape}")
        if np.any(matrix[3] != (0.0, 0.0, 0.0, 1.0)):
            raise GeometryError(f"transform's last row must be (0, 0, 0, 1), not {format_vector(matrix[3])}")
        rot = matrix[:3, :3]
        gram = rot.T @ rot
        s2 = np.trace(gram) / 3.0
        if np.abs(gram - s2 * np.eye(3)).max() > 1e-9 * s2:
            raise GeometryError("transform must be a rotation with one uniform scale factor (R^T R = s^2 I); "
                                f"this one scales or shears unevenly: R^T R = {np.array2string(gram, precision=4)}")
        if np.linalg.det(rot) <= 0:
            raise GeometryError("transform must preserve orientation (positive determinant)")
        tri = self.triangles @ rot.T + matrix[:3, 3]
        return _with_triangles(self, tri)

    def __add__(self, other: "Geometry") -> "Geometry":
        return combine(self, other)


def format_vector(v, fmt: str = ".3g") -> str:
    """A short vector for messages, e.g. ``(0.003, 1e-06, -2.5)``: every entry to 3 significant digits."""
    return "(" + ", ".join(format(float(x), fmt) for x in np.ravel(v)) + ")"


def _facet_normals(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        normals = cross / norm[:, None]
    return normals, norm


def _with_triangles(geom: Geometry, triangles: np.ndarray) -> Geometry:
    normals, _ = _facet_normals(triangles)
    return Geometry(np.ascontiguousarray(triangles), normals, geom.facet_vertices, geom.facet_tag,
                    geom.tag_names, geom.parts, geom.fluid_at_infinity)


def empty_geometry() -> Geometry:
    """No surface at all: the whole grid box is fluid (box-shaped vessels such as the seed's beds)."""
    return Geometry(np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64),
                    np.zeros(0, dtype=np.int32), ("box",), (), 1.0)


def combine(*geoms: Geometry) -> Geometry:
    """One geometry from several: vessels (fluid inside) and obstacles (fluid outside).

    The bodies must not overlap one another (the cut-cell step detects overlaps and says so).
    Each part's vertex numbering is shifted past the previous parts', so that facets of
    different parts never count as touching.
    """
    if not geoms:
        raise GeometryError("combine() needs at least one geometry")
    triangles, normals, vertex_ids, tags, parts = [], [], [], [], []
    tag_names: list[str] = []
    offset = 0
    vertex_offset = 0
    for g in geoms:
        triangles.append(g.triangles)
        normals.append(g.normals)
        vertex_ids.append(g.facet_vertices + vertex_offset)
        if g.n_facets:
            vertex_offset += int(g.facet_vertices.max()) + 1
        remap = np.array([_tag_index(tag_names, name) for name in g.tag_names], dtype=np.int32)
        tags.append(remap[g.facet_tag] if len(remap) else g.facet_tag)
        for p in g.parts:
            parts.append(Part(p.name, p.fluid, slice(p.facets.start + offset, p.facets.stop + offset)))
        offset += g.n_facets
    has_vessel = any(p.fluid == "inside" for p in parts)
    return Geometry(np.concatenate(triangles), np.concatenate(normals), np.concatenate(vertex_ids),
                    np.concatenate(tags), tuple(tag_names), tuple(parts), 0.0 if has_vessel else 1.0)


def _tag_index(names: list[str], name: str) -> int:
    if name not in names:
        names.append(name)
    return names.index(name)


def _physical_name(name: str, tag: int) -> str:
    """Name of a gmsh physical group: its own, ``physical <tag>`` when unnamed, ``untagged`` for tag 0."""
    return name or (f"physical {tag}" if tag > 0 else "untagged")


def _check_fluid(fluid) -> None:
    if fluid not in ("inside", "outside"):
        raise GeometryError(f"fluid must be 'inside' (vessel) or 'outside' (obstacle), not {fluid!r}")


def _positive_number(value, what: str) -> float:
    """``value`` as a float, or GeometryError unless it is a finite positive real number (not a string)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (np.isfinite(value) and value > 0):
        raise GeometryError(f"{what} must be a positive number, not {value!r}")
    return float(value)


def load_geometry(path, scale: float = 1.0, fluid: str = "inside", mesh_size: float | None = None,
                  name: str | None = None) -> Geometry:
    """Load a closed surface and orient it for the cut-cell step.

    Parameters
    ----------
    path : STL/OBJ/PLY (trimesh); .geo/.step/.stp/.brep/.iges (gmsh, surface-meshed here);
        .msh/.vtu/.vtk (meshio: triangles and quads, tagged by gmsh physical group where the
        file has them, or the boundary of linear tetrahedra/pyramids/wedges/hexahedra)
    scale : factor from file units to metres (1e-3 for a file in mm)
    fluid : "inside" (a vessel) or "outside" (an obstacle)
    mesh_size : largest surface element size for gmsh formats [file units]; default gmsh's own
    name : name of the part (default: the file stem)
    """
    path = os.fspath(path)
    _check_fluid(fluid)
    if not os.path.isfile(path):
        raise GeometryError(f"geometry file not found: {path}")
    ext = os.path.splitext(path)[1].lower()
    if ext not in SUPPORTED_FORMATS:
        raise GeometryError(f"unknown geometry format {ext!r} of {path}; supported: {', '.join(SUPPORTED_FORMATS)}")
    if os.path.getsize(path) == 0:
        raise GeometryError(f"geometry file is empty: {path}")
    scale = _positive_number(scale, "scale")
    if mesh_size is not None:
        mesh_size = _positive_number(mesh_size, "mesh_size")
    part_name = name or os.path.splitext(os.path.basename(path))[0]
    try:
        if ext in TRIMESH_FORMATS:
            vertices, faces, tags, tag_names = _read_trimesh(path)
        elif ext in GMSH_FORMATS:
            vertices, faces, tags, tag_names = _read_gmsh(path, mesh_size)
        else:
            vertices, faces, tags, tag_names = _read_meshio(path)
    except GeometryError:
        raise
    except SystemExit as exc:  # meshio ends the program on a file it cannot parse: keep the caller alive
        raise GeometryError(f"could not read {path}: its reader gave up (exit status {exc.code}); "
                            f"is the file corrupt, or not really {ext}?") from exc
    except Exception as exc:  # a reader's own error: say which file and why
        raise GeometryError(f"could not read {path}: {type(exc).__name__}: {exc}") from exc
    if len(faces) == 0:
        raise GeometryError(f"{path} holds no surface triangles")
    if not tag_names:
        tag_names = (part_name,)
        tags = np.zeros(len(faces), dtype=np.int32)
    return surface_geometry(np.asarray(vertices, dtype=float) * scale, faces, fluid=fluid, name=part_name,
                            facet_tag=tags, tag_names=tag_names, source=path)


def surface_geometry(vertices, faces, fluid: str = "inside", name: str = "surface", facet_tag=None,
                     tag_names=None, source: str | None = None) -> Geometry:
    """A `Geometry` from vertex and face arrays (already in metres): checks and orients it.

    Steps, in this order: merge vertices closer than `MERGE_TOLERANCE` times the model size;
    drop faces with a repeated corner (topologically empty: their two copies of an edge
    cancel); check that every edge is shared by exactly two faces; orient every connected
    body outward, then turn the cavities (bodies nested inside an odd number of others) inward;
    finally drop the zero-area faces (e.g. ones closing a T-junction), which the closedness
    check needed but which carry no area and no normal.

    Raises `GeometryError` for a surface that is not closed (with the count and location of
    the open edges), has edges shared by more than two facets, or encloses no volume.
    """
    import trimesh

    where = source or name
    _check_fluid(fluid)
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise GeometryError(f"{where}: need (V, 3) vertices and (F, 3) triangles")
    if len(faces) == 0:
        raise GeometryError(f"{where}: no triangles")
    index = faces.astype(np.int64)
    if not np.array_equal(index, faces) or index.min() < 0 or index.max() >= len(vertices):
        raise GeometryError(f"{where}: triangles must be integer indices into the {len(vertices)} vertices")
    faces = index
    if not np.all(np.isfinite(vertices[np.unique(faces)])):
        raise GeometryError(f"{where}: vertex coordinates are not all finite")
    facet_tag = np.zeros(len(faces), dtype=np.int32) if facet_tag is None else np.asarray(facet_tag, dtype=np.int32)
    if facet_tag.shape != (len(faces),):
        raise GeometryError(f"{where}: {facet_tag.shape} facet tags for {len(faces)} triangles")
    tag_names = tuple(tag_names) if tag_names else (name,)

    vertices, faces = _merge_vertices(vertices, faces, where)
    distinct = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])
    faces, facet_tag = faces[distinct], facet_tag[distinct]
    if len(faces) == 0:
        raise GeometryError(f"{where}: every triangle has a repeated corner (all vertices merged into lines or points)")
    _check_closed(vertices, faces, where)

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    mesh.fix_normals(multibody=True)
    oriented = np.asarray(mesh.faces, dtype=np.int64)
    if oriented.shape != faces.shape or not np.array_equal(np.sort(oriented, axis=1), np.sort(faces, axis=1)):
        raise GeometryError(f"{where}: orienting the surface reordered its facets")  # tags would no longer match
    faces = oriented
    body = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(faces))
    volume = _body_volumes(vertices, faces, body, where)
    depth = _nesting_depth(vertices[faces], body)
    # outward (volume > 0) unless a cavity; trimesh measures volumes about the origin, which
    # can get the sign wrong for a small body far from it, so the sign is taken from here
    flip = ((volume < 0) != (depth % 2 == 1))[body]
    faces[flip] = faces[flip, ::-1]

    triangles = vertices[faces]
    normals, twice_area = _facet_normals(triangles)
    keep = twice_area > 0  # degenerate facets carry no area and no normal
    triangles, normals, faces, facet_tag = triangles[keep], normals[keep], faces[keep], facet_tag[keep]
    if fluid == "outside":
        triangles = triangles[:, ::-1, :]
        faces = faces[:, ::-1]
        normals = -normals
    part = Part(name, fluid, slice(0, len(triangles)))
    return Geometry(np.ascontiguousarray(triangles), np.ascontiguousarray(normals), np.ascontiguousarray(faces),
                    facet_tag, tag_names, (part,), 0.0 if fluid == "inside" else 1.0)


def _merge_vertices(vertices: np.ndarray, faces: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Merge the corners that lie within `MERGE_TOLERANCE` × (largest bounding-box side) of each other.

    Returns the merged vertices (only those the faces use) and the faces renumbered into them.
    Groups are found by distance (a k-d tree), not by rounding coordinates, so two copies of a
    corner merge wherever they lie; each group keeps the coordinates of its first vertex, so
    exact input stays exact.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    used, faces = np.unique(faces, return_inverse=True)
    faces = faces.reshape(-1, 3)
    pts = vertices[used]
    extent = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
    if not extent > 0:
        raise GeometryError(f"{where}: all vertices lie at one point")
    # exact copies first (a lexicographic sort: cheap), then the near ones among the distinct points
    order = np.lexsort(pts.T[::-1])
    ranked = pts[order]
    new = np.r_[True, np.any(ranked[1:] != ranked[:-1], axis=1)]
    inverse = np.empty(len(pts), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    distinct = ranked[new]
    pairs = cKDTree(distinct).query_pairs(MERGE_TOLERANCE * extent, output_type="ndarray")
    n = len(distinct)
    if len(pairs):
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, group = connected_components(graph, directed=False)
    else:
        group = np.arange(n)
    group = group[inverse]  # group of every used vertex
    n_groups = int(group.max()) + 1
    leader = np.full(n_groups, len(pts), dtype=np.int64)
    np.minimum.at(leader, group, np.arange(len(pts)))
    order = np.argsort(leader, kind="stable")  # number the groups by their first vertex
    number = np.empty(n_groups, dtype=np.int64)
    number[order] = np.arange(n_groups)
    return pts[leader[order]], number[group][faces]


def _edges(faces: np.ndarray) -> np.ndarray:
    """(3F, 2) directed edges of the faces: all first edges (0->1), then all second, then all third."""
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


def _edge_key(edges: np.ndarray) -> np.ndarray:
    """One int64 per (directed) edge, for fast 1-D uniqueness tests (vertex numbers < 3e9)."""
    return edges[:, 0] * (int(edges.max()) + 1) + edges[:, 1]


def _check_closed(vertices: np.ndarray, faces: np.ndarray, where: str) -> None:
    """Raise with the count and location of edges not shared by exactly two facets."""
    edges = np.sort(_edges(faces), axis=1)
    _, first, counts = np.unique(_edge_key(edges), return_index=True, return_counts=True)
    unique = edges[first]
    for bad, what, advice in (
            (counts == 1, "open (boundary) edges: the surface is not watertight",
             "Close the surface (e.g. trimesh.repair.fill_holes) or fix it in CAD."),
            (counts > 2, "edges shared by more than two facets (non-manifold)",
             "Such edges come from duplicate facets or from bodies touching along an edge: delete the "
             "duplicates, and move touching bodies apart or union them into one in CAD.")):
        if bad.any():
            pts = vertices[unique[bad]].mean(axis=1)
            sample = "; ".join(format_vector(p, ".4g") for p in pts[:3])
            raise GeometryError(f"{where}: {int(bad.sum())} {what}; they lie within "
                                f"{format_vector(pts.min(axis=0), '.4g')} .. {format_vector(pts.max(axis=0), '.4g')}, "
                                f"e.g. at {sample}. {advice}")


def _body_volumes(vertices: np.ndarray, faces: np.ndarray, body: np.ndarray, where: str) -> np.ndarray:
    """Signed volume of every connected body, which must be wound consistently and enclose a volume.

    Consistent winding: every directed edge is run once.  The volumes are summed about each
    body's own centre, so that a small body far from the origin keeps its digits.
    """
    n_bodies = int(body.max()) + 1
    triangles = vertices[faces]
    centre = np.stack([np.bincount(body, weights=triangles[:, :, d].mean(axis=1), minlength=n_bodies)
                       for d in range(3)], axis=1) / np.bincount(body, minlength=n_bodies)[:, None]
    triangles = triangles - centre[body][:, None, :]
    _, inverse, counts = np.unique(_edge_key(_edges(faces)), return_inverse=True, return_counts=True)
    twice = counts[inverse.ravel()] > 1  # an edge run the same way by both its facets
    if twice.any():
        b = body[np.tile(np.arange(len(faces)), 3)[twice][0]]
        raise GeometryError(f"{where}: a body near {format_vector(centre[b])} cannot be oriented consistently "
                            "(not orientable)")
    volume = np.bincount(body, weights=np.einsum("ij,ij->i", triangles[:, 0],
                                                 np.cross(triangles[:, 1], triangles[:, 2])) / 6.0,
                         minlength=n_bodies)
    if np.any(volume == 0):
        b = int(np.argmin(np.abs(volume)))
        raise GeometryError(f"{where}: a body near {format_vector(centre[b])} encloses no volume")
    return volume


def _nesting_depth(triangles: np.ndarray, body: np.ndarray) -> np.ndarray:
    """For every body, the number of other bodies that contain it.

    Disjoint closed surfaces are either nested or apart, so one point of body A decides
    whether A lies inside body B: the centroid of A's largest facet (strictly inside that
    facet, so not on any other body), classified exactly by the winding number along a +z
    ray (`raycast`; ±1 inside, whichever way B is wound).  Only pairs whose bounding boxes nest
    are tested.
    """
    n_bodies = int(body.max()) + 1
    depth = np.zeros(n_bodies, dtype=np.int64)
    if n_bodies < 2:
        return depth
    normals, twice_area = _facet_normals(triangles)
    lo = np.full((n_bodies, 3), np.inf)
    hi = np.full((n_bodies, 3), -np.inf)
    np.minimum.at(lo, body, triangles.min(axis=1))
    np.maximum.at(hi, body, triangles.max(axis=1))
    largest = np.lexsort((twice_area, body))[np.cumsum(np.bincount(body, minlength=n_bodies)) - 1]
    probe = triangles[largest].mean(axis=1)  # probe[b]: a point on body b
    for b in range(n_bodies):
        inner = np.flatnonzero(np.all(lo[b] <= lo, axis=1) & np.all(hi <= hi[b], axis=1))
        inner = inner[inner != b]
        if len(inner) == 0:
            continue
        mine = body == b
        tri_b, nrm_b = np.ascontiguousarray(triangles[mine]), np.ascontiguousarray(normals[mine])
        for a in inner:
            x, y, z = probe[a]
            ptr, pos, sgn = line_crossings(tri_b, nrm_b, 2, np.array([x]), np.array([y]))
            if abs(indicator_on_lines(ptr, pos, sgn, np.array([z]), 0.0)[0, 0]) > 0.5:
                depth[a] += 1
    return depth


def _read_trimesh(path: str):
    import trimesh

    loaded = trimesh.load(path, force="mesh", process=False)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise GeometryError(f"{path} holds no surface triangles")
    return np.asarray(loaded.vertices), np.asarray(loaded.faces), None, ()


GMSH_SAVED_OPTIONS = ("General.Terminal", "Mesh.MeshSizeMax", "Mesh.MeshSizeMin")


def _read_gmsh(path: str, mesh_size: float | None):
    """Surface-mesh a gmsh/CAD file; facets are tagged by their physical surface group.

    The file is loaded into a model of its own, so a gmsh session the caller already has open
    survives: gmsh is initialised (and finalised) here only when it was not running, the
    caller's current model is made current again, and the options set here are restored.
    """
    import gmsh

    own_session = not gmsh.isInitialized()
    if own_session:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    previous_model = gmsh.model.getCurrent()
    saved = {opt: gmsh.option.getNumber(opt) for opt in GMSH_SAVED_OPTIONS}
    model = "cutcell_pic_load"
    while model in gmsh.model.list():
        model += "_"
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add(model)
        try:
            gmsh.merge(path)
            return _mesh_current_gmsh_model(path, mesh_size)
        finally:
            gmsh.model.setCurrent(model)
            gmsh.model.remove()
    finally:
        if own_session:
            gmsh.finalize()
        else:
            for opt, value in saved.items():
                gmsh.option.setNumber(opt, value)
            gmsh.model.setCurrent(previous_model)


def _mesh_current_gmsh_model(path: str, mesh_size: float | None):
    """Triangles of the current gmsh model's 2D mesh, generated here; see `_read_gmsh`."""
    import gmsh

    if mesh_size is not None:
        gmsh.option.setNumber("Mesh.MeshSizeMax", float(mesh_size))
        gmsh.option.setNumber("Mesh.MeshSizeMin", 0.0)
    gmsh.model.mesh.clear()
    gmsh.model.mesh.generate(2)
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    index = np.full(int(node_tags.max()) + 1 if len(node_tags) else 1, -1, dtype=np.int64)
    index[node_tags.astype(np.int64)] = np.arange(len(node_tags))
    vertices = coords.reshape(-1, 3)
    group_of_surface: dict[int, int] = {}
    tag_names: list[str] = []
    for dim, ptag in gmsh.model.getPhysicalGroups(2):
        pname = _physical_name(gmsh.model.getPhysicalName(dim, ptag), ptag)
        for ent in gmsh.model.getEntitiesForPhysicalGroup(dim, ptag):
            group_of_surface.setdefault(int(ent), _tag_index(tag_names, pname))
    faces, tags = [], []
    for _, surf in gmsh.model.getEntities(2):
        etypes, _, enodes = gmsh.model.mesh.getElements(2, surf)
        for etype, nodes in zip(etypes, enodes):
            if etype != 2:  # 3-node triangles only (order-1 surface mesh)
                raise GeometryError(f"{path}: surface {surf} has gmsh elements of type {etype}; need a linear triangle mesh")
            tri = index[nodes.astype(np.int64)].reshape(-1, 3)
            faces.append(tri)
            if tag_names:
                tag = group_of_surface.get(int(surf))
                if tag is None:
                    tag = _tag_index(tag_names, "untagged")
                tags.append(np.full(len(tri), tag, dtype=np.int32))
    if not faces:
        raise GeometryError(f"{path}: gmsh produced no surface triangles (is there a closed volume?)")
    return vertices, np.concatenate(faces), (np.concatenate(tags) if tags else None), tuple(tag_names)


def _read_meshio(path: str):
    """Boundary triangles of a meshio mesh.

    A mesh with volume cells gives the boundary of its volume cells only (any triangles or
    quads it also stores are the same boundary, or internal faces, and are ignored); faces are
    matched across all cell blocks, so cells split over several blocks (gmsh volumes) join.
    A surface mesh gives its triangles and quads, tagged by their gmsh physical group when the
    file has them.  Linear cells only: higher-order cells would be cut along wrong faces.
    """
    import meshio

    mesh = meshio.read(path)
    kinds = sorted({b.type for b in mesh.cells})
    volume = [b for b in mesh.cells if b.type.startswith(VOLUME_CELL_PREFIXES)]
    points = np.asarray(mesh.points, dtype=float)[:, :3]
    if volume:
        _linear_only(path, {b.type for b in volume} - set(VOLUME_CELL_FACES))
        return points, _volume_boundary(volume), None, ()
    surface = [(i, b) for i, b in enumerate(mesh.cells) if b.type.startswith(SURFACE_CELL_PREFIXES)]
    if not surface:
        raise GeometryError(f"{path} holds no triangles, quads, tetrahedra, pyramids, wedges or hexahedra "
                            f"(found: {kinds or 'nothing'})")
    _linear_only(path, {b.type for _, b in surface} - {"triangle", "quad"})
    physical = mesh.cell_data.get("gmsh:physical")
    names = {(int(v[0]), int(v[1])): k for k, v in mesh.field_data.items() if np.size(v) >= 2}
    faces, tags, tag_names = [], [], []
    for i, block in surface:
        data = np.asarray(block.data, dtype=np.int64)
        halves = [data] if block.type == "triangle" else [data[:, [0, 1, 2]], data[:, [0, 2, 3]]]
        faces += halves
        if physical is not None:
            ptag = np.asarray(physical[i], dtype=np.int64).ravel()
            present, which = np.unique(ptag, return_inverse=True)
            ids = np.array([_tag_index(tag_names, _physical_name(names.get((int(t), 2), ""), int(t)))
                            for t in present], dtype=np.int32)[which.ravel()]
            tags += [ids] * len(halves)
    if tag_names == ["untagged"]:  # no physical groups at all: the part name tags the facets
        tags, tag_names = [], []
    return points, np.concatenate(faces), (np.concatenate(tags) if tags else None), tuple(tag_names)


def _linear_only(path: str, other_kinds: set[str]) -> None:
    if other_kinds:
        raise GeometryError(f"{path} has cells of type {', '.join(sorted(other_kinds))}: linear cells only "
                            "(triangles and quads, or tetrahedra, pyramids, wedges and hexahedra); "
                            "export the mesh at order 1")


def _volume_boundary(blocks) -> np.ndarray:
    """Triangles of the boundary of linear volume cells: the faces that belong to one cell only.

    The faces of all blocks are pooled, triangles and quads separately (a triangle never
    matches a quad); boundary quads are split into two triangles.
    """
    tri, quad = [np.zeros((0, 3), np.int64)], [np.zeros((0, 4), np.int64)]
    for block in blocks:
        data = np.asarray(block.data, dtype=np.int64)
        tri_faces, quad_faces = VOLUME_CELL_FACES[block.type]
        tri += [data[:, f] for f in tri_faces]
        quad += [data[:, f] for f in quad_faces]
    tri = _boundary_faces(np.concatenate(tri))
    quad = _boundary_faces(np.concatenate(quad))
    return np.concatenate([tri, quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]])


def _boundary_faces(faces: np.ndarray) -> np.ndarray:
    """Faces (triangles or quads) of volume cells that belong to one cell only: the boundary."""
    if len(faces) == 0:
        return faces
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inverse.ravel()] == 1]
