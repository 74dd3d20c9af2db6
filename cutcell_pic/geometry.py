"""Loading closed triangle surfaces (STL/OBJ/PLY, gmsh CAD, meshio meshes) into a `Geometry`.

A `Geometry` is a triangle soup oriented so that every facet normal points **out of the fluid**
(into the wall).  A vessel (``fluid="inside"``) keeps its outward normals; an obstacle
(``fluid="outside"``) has them flipped.  Vessels and obstacles combine with ``+``: the fluid is
the inside of the vessels minus the obstacles, which is what the divergence-theorem sums of the
cut-cell step compute when the bodies do not overlap.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .errors import GeometryError

TRIMESH_FORMATS = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf")
GMSH_FORMATS = (".geo", ".step", ".stp", ".brep", ".iges", ".igs")
MESHIO_FORMATS = (".msh", ".vtu", ".vtk", ".xdmf", ".med", ".inp")
SUPPORTED_FORMATS = TRIMESH_FORMATS + GMSH_FORMATS + MESHIO_FORMATS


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
    facet_neighbors : (F, 3) int64, the facets sharing each edge (-1 where none)
    facet_tag : (F,) int32 index into ``tag_names`` (gmsh physical groups, or the part name)
    tag_names : names of the tags
    parts : the bodies this geometry was combined from
    fluid_at_infinity : 1.0 when there is no vessel (fluid surrounds the obstacles), else 0.0
    """

    triangles: np.ndarray
    normals: np.ndarray
    facet_neighbors: np.ndarray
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

        For obstacles alone (fluid at infinity) this is minus the obstacles' volume.
        """
        t = self.triangles
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    def transformed(self, matrix: np.ndarray) -> "Geometry":
        """The geometry moved by a 4x4 rigid (or uniformly scaled) homogeneous transform."""
        matrix = np.asarray(matrix, dtype=float)
        rot = matrix[:3, :3]
        if np.linalg.det(rot) <= 0:
            raise GeometryError("transform must preserve orientation (positive determinant)")
        tri = self.triangles @ rot.T + matrix[:3, 3]
        return _with_triangles(self, tri)

    def __add__(self, other: "Geometry") -> "Geometry":
        return combine(self, other)


def _facet_normals(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        normals = cross / norm[:, None]
    return normals, norm


def _with_triangles(geom: Geometry, triangles: np.ndarray) -> Geometry:
    normals, _ = _facet_normals(triangles)
    return Geometry(np.ascontiguousarray(triangles), normals, geom.facet_neighbors, geom.facet_tag,
                    geom.tag_names, geom.parts, geom.fluid_at_infinity)


def combine(*geoms: Geometry) -> Geometry:
    """One geometry from several: vessels (fluid inside) and obstacles (fluid outside).

    The bodies must not overlap one another (the cut-cell step detects overlaps and says so).
    """
    if not geoms:
        raise GeometryError("combine() needs at least one geometry")
    triangles, normals, neighbors, tags, parts = [], [], [], [], []
    tag_names: list[str] = []
    offset = 0
    for g in geoms:
        triangles.append(g.triangles)
        normals.append(g.normals)
        neighbors.append(np.where(g.facet_neighbors >= 0, g.facet_neighbors + offset, -1))
        remap = np.array([_tag_index(tag_names, name) for name in g.tag_names], dtype=np.int32)
        tags.append(remap[g.facet_tag] if len(remap) else g.facet_tag)
        for p in g.parts:
            parts.append(Part(p.name, p.fluid, slice(p.facets.start + offset, p.facets.stop + offset)))
        offset += g.n_facets
    has_vessel = any(p.fluid == "inside" for p in parts)
    return Geometry(np.concatenate(triangles), np.concatenate(normals), np.concatenate(neighbors),
                    np.concatenate(tags), tuple(tag_names), tuple(parts), 0.0 if has_vessel else 1.0)


def _tag_index(names: list[str], name: str) -> int:
    if name not in names:
        names.append(name)
    return names.index(name)


def load_geometry(path, scale: float = 1.0, fluid: str = "inside", mesh_size: float | None = None,
                  name: str | None = None) -> Geometry:
    """Load a closed surface and orient it for the cut-cell step.

    Parameters
    ----------
    path : STL/OBJ/PLY (trimesh); .geo/.step/.stp/.brep/.iges (gmsh, surface-meshed here);
        .msh/.vtu/.vtk (meshio: triangles and quads, or the boundary of tetrahedra/hexahedra)
    scale : factor from file units to metres (1e-3 for a file in mm)
    fluid : "inside" (a vessel) or "outside" (an obstacle)
    mesh_size : largest surface element size for gmsh formats [file units]; default gmsh's own
    name : name of the part (default: the file stem)
    """
    path = os.fspath(path)
    if fluid not in ("inside", "outside"):
        raise GeometryError(f"fluid must be 'inside' (vessel) or 'outside' (obstacle), not {fluid!r}")
    if not os.path.isfile(path):
        raise GeometryError(f"geometry file not found: {path}")
    ext = os.path.splitext(path)[1].lower()
    if ext not in SUPPORTED_FORMATS:
        raise GeometryError(f"unknown geometry format {ext!r} of {path}; supported: {', '.join(SUPPORTED_FORMATS)}")
    if os.path.getsize(path) == 0:
        raise GeometryError(f"geometry file is empty: {path}")
    if not (np.isfinite(scale) and scale > 0):
        raise GeometryError(f"scale must be a positive number, not {scale!r}")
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

    Raises `GeometryError` for a surface that is not closed (with the count and location of
    the open edges), has edges shared by more than two facets, or encloses no volume.
    """
    import trimesh

    where = source or name
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise GeometryError(f"{where}: need (V, 3) vertices and (F, 3) triangles")
    if not np.all(np.isfinite(vertices)):
        raise GeometryError(f"{where}: vertex coordinates are not all finite")
    facet_tag = np.zeros(len(faces), dtype=np.int32) if facet_tag is None else np.asarray(facet_tag, dtype=np.int32)
    tag_names = tuple(tag_names) if tag_names else (name,)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=True, validate=False)
    if len(mesh.faces) != len(faces):  # keep tags aligned with faces
        raise GeometryError(f"{where}: the surface lost facets while merging vertices")
    _check_closed(mesh, where)
    mesh.fix_normals(multibody=True)
    bodies = trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(len(mesh.faces)))
    for body in bodies:
        sub = mesh.submesh([body], append=True, repair=False)
        if not sub.is_winding_consistent:
            raise GeometryError(f"{where}: a body near {sub.centroid} cannot be oriented consistently (not orientable)")
        if sub.volume <= 0:
            raise GeometryError(f"{where}: a body near {sub.centroid} encloses no volume")
    triangles = mesh.vertices[mesh.faces]
    normals, twice_area = _facet_normals(triangles)
    keep = twice_area > 0  # degenerate facets carry no area and no normal
    neighbors = _facet_neighbors(mesh, keep)
    triangles, normals, facet_tag = triangles[keep], normals[keep], facet_tag[keep]
    if fluid == "outside":
        triangles = triangles[:, ::-1, :]
        normals = -normals
    part = Part(name, fluid, slice(0, len(triangles)))
    return Geometry(np.ascontiguousarray(triangles), np.ascontiguousarray(normals), neighbors, facet_tag,
                    tag_names, (part,), 0.0 if fluid == "inside" else 1.0)


def _check_closed(mesh, where: str) -> None:
    """Raise with the count and location of edges not shared by exactly two facets."""
    edges = mesh.edges_sorted
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    for bad, what in ((counts == 1, "open (boundary) edges: the surface is not watertight"),
                      (counts > 2, "edges shared by more than two facets (non-manifold)")):
        if bad.any():
            pts = mesh.vertices[unique[bad]].mean(axis=1)
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            sample = "; ".join(np.array2string(p, precision=4) for p in pts[:3])
            raise GeometryError(f"{where}: {int(bad.sum())} {what}; they lie within "
                                f"{np.array2string(lo, precision=4)} .. {np.array2string(hi, precision=4)}, "
                                f"e.g. at {sample}. Close the surface (e.g. trimesh.repair.fill_holes) or fix it in CAD.")


def _facet_neighbors(mesh, keep: np.ndarray) -> np.ndarray:
    """(F_kept, 3) edge neighbours among the kept facets, -1 where none."""
    new_index = np.cumsum(keep) - 1
    new_index[~keep] = -1
    pairs = new_index[np.asarray(mesh.face_adjacency, dtype=np.int64).reshape(-1, 2)]
    pairs = pairs[(pairs >= 0).all(axis=1)]
    src = np.concatenate([pairs[:, 0], pairs[:, 1]])
    dst = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    first = np.searchsorted(src, src, side="left")
    slot = np.arange(len(src)) - first
    ok = slot < 3
    nb = np.full((int(keep.sum()), 3), -1, dtype=np.int64)
    nb[src[ok], slot[ok]] = dst[ok]
    return nb


def _read_trimesh(path: str):
    import trimesh

    loaded = trimesh.load(path, force="mesh", process=False)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise GeometryError(f"{path} holds no surface triangles")
    return np.asarray(loaded.vertices), np.asarray(loaded.faces), None, ()


def _read_gmsh(path: str, mesh_size: float | None):
    """Surface-mesh a gmsh/CAD file; facets are tagged by their physical surface group."""
    import gmsh

    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(path)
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
            pname = gmsh.model.getPhysicalName(dim, ptag) or f"physical {ptag}"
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
    finally:
        gmsh.finalize()
    if not faces:
        raise GeometryError(f"{path}: gmsh produced no surface triangles (is there a closed volume?)")
    faces = np.concatenate(faces)
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces], (np.concatenate(tags) if tags else None), tuple(tag_names)


def _read_meshio(path: str):
    """Boundary triangles of a meshio mesh: its triangles and quads, or the hull of its volume cells."""
    import meshio

    mesh = meshio.read(path)
    surface, tets = [], []
    for block in mesh.cells:
        data = np.asarray(block.data, dtype=np.int64)
        if block.type == "triangle":
            surface.append(data)
        elif block.type == "quad":
            surface.append(np.concatenate([data[:, [0, 1, 2]], data[:, [0, 2, 3]]]))
        elif block.type == "tetra":
            tets.append(np.concatenate([data[:, [0, 2, 1]], data[:, [0, 1, 3]],
                                          data[:, [0, 3, 2]], data[:, [1, 2, 3]]]))
        elif block.type == "hexahedron":
            quads = _boundary_faces(np.concatenate([data[:, [0, 3, 2, 1]], data[:, [4, 5, 6, 7]], data[:, [0, 1, 5, 4]],
                                                    data[:, [1, 2, 6, 5]], data[:, [2, 3, 7, 6]], data[:, [3, 0, 4, 7]]]))
            surface.append(np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]))
    if tets:
        surface.append(_boundary_faces(np.concatenate(tets)))
    if surface:
        faces = np.concatenate(surface)
    else:
        kinds = sorted({b.type for b in mesh.cells})
        raise GeometryError(f"{path} holds no triangles, quads, tetrahedra or hexahedra (found: {kinds or 'nothing'})")
    return np.asarray(mesh.points, dtype=float)[:, :3], faces, None, ()


def _boundary_faces(faces: np.ndarray) -> np.ndarray:
    """Faces (triangles or quads) of volume cells that belong to one cell only: the boundary."""
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inverse.ravel()] == 1]
