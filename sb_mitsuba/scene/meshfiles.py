"""Mesh files read before Mitsuba loads them: their faces checked (none at all, polygons that
fan triangulation would fold) and the texture their material names (OBJ ``map_Kd``, PLY
``comment TextureFile``), so every refusal says what is wrong with which file.

Owns the text-level reading of OBJ and PLY files; it must not load meshes or images.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError


def no_faces(path: Path, n_vertices: int) -> str:
    return (f"mesh {path} has no faces ({n_vertices} vertices, no triangles or polygons), so "
            "it has no surface to carry a texture; export the mesh itself, not its vertices "
            "or a point cloud")


def check_obj_faces(path: Path, notices: list[str] | None = None) -> bool:
    """Check an OBJ's faces before Mitsuba loads it: refuse a mesh without faces, and a polygon
    that fan triangulation (Mitsuba's, which every render and output uses) would fold over
    itself (a concave n-gon). Quads and convex n-gons are kept, triangulated as Mitsuba does
    (a fan from each polygon's first corner: UVs and normals stay per corner), with a notice.
    Returns whether the OBJ has normals of its own (``vn`` lines)."""
    has_normals, n_faces, positions, polygons = False, 0, [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            if line.startswith("v "):
                positions.append(line.split()[1:4])
            elif line.startswith("vn "):
                has_normals = True
            elif line.startswith("f "):
                n_faces += 1
                corners = line.split()[1:]
                if len(corners) > 3:
                    polygons.append((lineno, len(positions), corners))
    if n_faces == 0:
        raise InputError(no_faces(path, len(positions)))
    if polygons:
        _check_fans(path, positions, polygons)
        if notices is not None:
            notices.append(f"mesh {path.name}: triangulated {len(polygons)} polygons (quads or "
                           "n-gons) as Mitsuba does: a fan from each one's first corner")
    return has_normals


def _check_fans(path: Path, positions: list, polygons: list) -> None:
    """Refuse the first polygon whose fan triangles do not all face its own normal."""
    try:
        pos = np.asarray(positions, np.float64)
        tris, owner = [], []
        for k, (_, n_before, corners) in enumerate(polygons):
            idx = [int(c.split("/")[0]) for c in corners]
            idx = [i - 1 if i > 0 else n_before + i for i in idx]
            tris += [(idx[0], idx[i], idx[i + 1]) for i in range(1, len(idx) - 1)]
            owner += [k] * (len(idx) - 2)
        t = pos[np.asarray(tris)]
    except (ValueError, IndexError):
        return  # malformed: Mitsuba's loader reports it
    cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    owner = np.asarray(owner)
    normal = np.zeros((len(polygons), 3))
    np.add.at(normal, owner, cross)
    dots = np.einsum("ij,ij->i", cross, normal[owner])
    scale = np.linalg.norm(cross, axis=1) * np.linalg.norm(normal[owner], axis=1)
    bad = np.nonzero(dots < -1e-9 * np.maximum(scale, 1e-300))[0]
    if len(bad):
        lineno, _, corners = polygons[owner[bad[0]]]
        raise InputError(
            f"mesh {path}:{lineno} has a concave face with {len(corners)} vertices that "
            "triangulating it from its first corner (as Mitsuba does) would fold; triangulate "
            "the mesh first (Blender: Triangulate Faces; trimesh: load and re-export)")


def _ply_header(path: Path) -> list[str]:
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    end = head.find(b"end_header")
    return head[:end if end >= 0 else len(head)].decode("ascii", "replace").splitlines()


def check_ply_faces(path: Path) -> None:
    """Refuse a PLY without faces (Mitsuba's message would not say so)."""
    header = _ply_header(path)
    faces = [ln.split() for ln in header if ln.startswith("element face")]
    n_vertices = next((ln.split()[2] for ln in header if ln.startswith("element vertex")), "0")
    if not faces or faces[0][2:3] == ["0"]:
        raise InputError(no_faces(path, int(n_vertices) if n_vertices.isdigit() else 0))


def ply_texture(path: Path) -> Path | None:
    """The texture a PLY names in a ``comment TextureFile NAME`` header line, if any."""
    for ln in _ply_header(path):
        parts = ln.split(maxsplit=2)
        if len(parts) == 3 and parts[0] == "comment" and parts[1] == "TextureFile":
            return path.parent / parts[2].strip()
    return None


def obj_texture(path: Path) -> Path | None:
    mtllibs = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.startswith("mtllib"):
                mtllibs.append(line.split(maxsplit=1)[1].strip())
    for lib in mtllibs:
        mtl = path.parent / lib
        if not mtl.exists():
            continue
        for line in mtl.read_text(errors="replace").splitlines():
            parts = line.split()
            if parts and parts[0] == "map_Kd" and len(parts) > 1:
                return mtl.parent / parts[-1]
    return None
