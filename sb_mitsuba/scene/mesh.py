"""A triangle mesh with UVs (:class:`MeshData`), read from Mitsuba, checked, welded normals.

Owns the mesh arrays every stage shares and the checks a mesh must pass before it is
stylized; it must not read scene files (scene.py, shapes.py do) nor render.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .meshfiles import no_faces


@dataclass
class MeshData:
    """A triangle mesh with per-vertex UVs in Mitsuba's convention.

    Attributes:
        vertices: ``(N, 3)`` float32 world-space positions.
        faces: ``(F, 3)`` int32 vertex indices.
        uvs: ``(N, 2)`` float32 texture coordinates; ``v`` runs *down* the texture image
            (Mitsuba flips OBJ's ``v`` on load), so texel ``(row, col) = (v·H, u·W)``.
        normals: ``(N, 3)`` float32 or None.
        occluders: see below.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    normals: np.ndarray | None = None
    #: geometry rendered with the mesh but never stylized (a multi-shape scene's untextured
    #: shapes, shapes.py): it hides what it covers from the views. Its UVs are not used.
    occluders: MeshData | None = None

    def content_hash(self) -> bytes:
        own = b"".join(np.ascontiguousarray(a).tobytes()
                       for a in (self.vertices, self.faces, self.uvs))
        if self.occluders is None:
            return own
        return own + b"occluders" + self.occluders.content_hash()

    def obj_uvs(self) -> np.ndarray:
        """``(N, 2)`` float64 UVs in the OBJ convention (``v`` up)."""
        uv = self.uvs.astype(np.float64).copy()
        uv[:, 1] = 1.0 - uv[:, 1]
        return uv

    def to_trimesh(self):
        """A trimesh with OBJ-convention UVs (``v`` up), for the guidance generator and the
        chart sampler (export takes a MeshData as it is)."""
        import trimesh  # local: 0.3–0.7 s to import; only where trimesh does the work

        m = trimesh.Trimesh(self.vertices, self.faces, process=False,
                            vertex_normals=self.normals)
        m.visual = trimesh.visual.TextureVisuals(uv=self.obj_uvs())
        return m


def check_mesh(mesh: MeshData, src: Path) -> MeshData:
    if len(mesh.faces) == 0:
        raise InputError(no_faces(src, len(mesh.vertices)))
    if mesh.uvs is None or len(mesh.uvs) != len(mesh.vertices):
        raise InputError(
            f"mesh {src} has no texture coordinates (UVs); the texture cannot be stylized "
            "without them. Unwrap it first (e.g. Blender's Smart UV Project), or pass "
            "--unwrap to unwrap it automatically with xatlas"
        )
    v = mesh.vertices[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    if not np.isfinite(mesh.vertices).all():
        raise InputError(f"mesh {src} has non-finite vertex positions")
    if area.sum() <= 1e-12 * max(np.ptp(mesh.vertices, 0).max() ** 2, 1e-30):
        raise InputError(f"mesh {src} is degenerate: its triangles have zero total area")
    if not np.isfinite(mesh.uvs).all():
        raise InputError(f"mesh {src} has non-finite texture coordinates (NaN or infinite UVs); "
                         "re-export it, or unwrap it again (--unwrap)")
    t = mesh.uvs[mesh.faces].astype(np.float64)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    if 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum() <= 1e-12:
        raise InputError(f"mesh {src} has degenerate texture coordinates: its triangles have "
                         "zero area in texture space, so no texel can be stylized; unwrap it "
                         "again (e.g. --unwrap)")
    return mesh


def mesh_from_mitsuba(shape) -> MeshData:
    import mitsuba as mi  # local: imported after the variant is chosen (variant.py)

    p = mi.traverse(shape)
    keys = set(p.keys())
    if "vertex_positions" not in keys:  # a built-in shape (rectangle): its own buffers
        v = np.array(shape.vertex_positions_buffer(), np.float32).reshape(-1, 3)
        f = np.array(shape.faces_buffer(), np.int64).reshape(-1, 3).astype(np.int32)
        uv = (np.array(shape.vertex_texcoords_buffer(), np.float32).reshape(-1, 2)
              if shape.has_vertex_texcoords() else None)
        return MeshData(v, f, uv, None)
    v = np.array(p["vertex_positions"], dtype=np.float32).reshape(-1, 3)
    f = np.array(p["faces"], dtype=np.int64).reshape(-1, 3).astype(np.int32)
    uv = (np.array(p["vertex_texcoords"], dtype=np.float32).reshape(-1, 2)
          if "vertex_texcoords" in keys and dr_width(p["vertex_texcoords"]) else None)
    n = (np.array(p["vertex_normals"], dtype=np.float32).reshape(-1, 3)
         if "vertex_normals" in keys and dr_width(p["vertex_normals"]) else None)
    return MeshData(v, f, uv, n)


def dr_width(x) -> int:
    import drjit as dr  # local: as mitsuba

    return int(dr.width(x))


def surface_points(vertices: np.ndarray, decimals: int = 6) -> np.ndarray:
    """``(N,)`` int64 id of each vertex's surface point: vertices at the same position (rounded
    to ``decimals``), the copies of a vertex split at a UV seam, share one id."""
    _, point = np.unique(np.round(np.asarray(vertices, np.float64), decimals), axis=0,
                         return_inverse=True)
    return point.reshape(-1)


def welded_normals(vertices: np.ndarray, faces: np.ndarray, decimals: int = 6) -> np.ndarray:
    """``(N, 3)`` float32 unit vertex normals, one per *position*: the area-weighted normals of
    every face around it, whichever copy of a split vertex (UV seam) each face uses.

    Why: Mitsuba computes an OBJ's missing normals per vertex *as split at UV seams*, so the
    two copies of a seam vertex get different normals (on spot up to 67°, median 13°) and a
    lit render's shading steps along every seam (up to 3 % of the brightness in a Cycles
    close-up of spot's GLB; issue 11, docs/DESIGN.md §7 optim).
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    point = surface_points(v, decimals)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 · area
    acc = np.zeros((int(point.max()) + 1, 3))
    for k in range(3):
        np.add.at(acc, point[f[:, k]], fn)
    n = acc[point]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 0, n / np.maximum(length, 1e-30), [0.0, 0.0, 1.0]).astype(np.float32)


def weld(mesh: MeshData) -> MeshData:
    """``mesh`` with :func:`welded_normals` (unchanged when it has no vertex normals)."""
    if mesh.normals is None:
        return mesh
    return MeshData(mesh.vertices, mesh.faces, mesh.uvs,
                    welded_normals(mesh.vertices, mesh.faces))


def merge_meshes(meshes: list[MeshData]) -> MeshData:
    """One :class:`MeshData` of ``meshes`` (vertices and faces concatenated; normals kept
    where every part has them); their occluders are not carried over."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    normals = (np.concatenate([m.normals for m in meshes]).astype(np.float32)
               if all(m.normals is not None for m in meshes) else None)
    uvs = [m.uvs if m.uvs is not None else np.zeros((len(m.vertices), 2), np.float32)
           for m in meshes]
    return MeshData(np.concatenate([m.vertices for m in meshes]).astype(np.float32),
                    np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)]
                                   ).astype(np.int32),
                    np.concatenate(uvs).astype(np.float32), normals)
