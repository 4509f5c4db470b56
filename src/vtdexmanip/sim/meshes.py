"""Triangle meshes of user objects: OBJ and STL readers, vertex welding, edge counts and enclosed volume,
and the density and colour a user object gets when its file gives none. Used by `sim/user_objects.py`
(mesh objects) and `sim/urdf.py` (a URDF's mesh links)."""

from __future__ import annotations

import numpy as np

DEFAULT_DENSITY = 500.0  # kg/m^3, a typical household object (plastic shells, wood, food)
DEFAULT_RGBA = (0.8, 0.8, 0.0, 1.0)  # the benchmark's object colour


def read_obj(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangles (F, 3) of a Wavefront OBJ; polygons are fan-triangulated."""
    verts, faces = [], []
    with open(path, "r", encoding="utf-8", errors="strict") as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                try:
                    verts.append([float(x) for x in parts[1:4]])
                except ValueError as err:
                    raise ValueError(f"user object {path}: line {lineno}: bad vertex {line.strip()!r}") from err
                if len(verts[-1]) != 3:
                    raise ValueError(f"user object {path}: line {lineno}: a vertex needs 3 coordinates")
            elif parts[0] == "f":
                try:
                    idx = [int(tok.split("/")[0]) for tok in parts[1:]]
                except ValueError as err:
                    raise ValueError(f"user object {path}: line {lineno}: bad face {line.strip()!r}") from err
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]  # 1-based, negatives count back
                if len(idx) < 3 or any(i < 0 or i >= len(verts) for i in idx):
                    raise ValueError(f"user object {path}: line {lineno}: face refers to a missing vertex "
                                     f"or has fewer than 3 corners: {line.strip()!r}")
                faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    return np.asarray(verts, dtype=float).reshape(-1, 3), np.asarray(faces, dtype=np.int64).reshape(-1, 3)


def read_stl(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (3F, 3) and triangles (F, 3) of an ASCII or binary STL (vertices not yet welded)."""
    with open(path, "rb") as fh:
        raw = fh.read()
    if len(raw) >= 84:
        count = int(np.frombuffer(raw, dtype="<u4", count=1, offset=80)[0])
        if len(raw) == 84 + 50 * count:  # binary; some binary files also start with "solid"
            rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            tris = np.frombuffer(raw, dtype=rec, count=count, offset=84)["v"].astype(float)
            return tris.reshape(-1, 3), np.arange(3 * count, dtype=np.int64).reshape(-1, 3)
    text = raw.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid") and text.strip():
        raise ValueError(f"user object {path}: not an STL file (neither binary nor ASCII 'solid ...'); "
                         "re-export it as STL")
    coords = []
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if parts and parts[0].lower() == "vertex":
            try:
                coords.append([float(x) for x in parts[1:4]])
            except ValueError as err:
                raise ValueError(f"user object {path}: line {lineno}: bad vertex {line.strip()!r}") from err
    if len(coords) % 3:
        raise ValueError(f"user object {path}: {len(coords)} vertices is not a whole number of triangles")
    verts = np.asarray(coords, dtype=float).reshape(-1, 3)
    return verts, np.arange(len(verts), dtype=np.int64).reshape(-1, 3)


def weld(verts: np.ndarray, faces: np.ndarray, rel_tol: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than `rel_tol` x the mesh size, drop unused vertices and degenerate faces."""
    if len(verts) == 0:
        return verts, faces
    size = float(np.max(verts.max(axis=0) - verts.min(axis=0)))
    tol = max(size, 1e-12) * rel_tol
    keys = np.round((verts - verts.min(axis=0)) / tol).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[ok]
    used = np.unique(faces)
    remap = np.full(len(first), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return verts[first][used], remap[faces]


def edge_face_counts(faces: np.ndarray) -> np.ndarray:
    """How many triangles share each distinct undirected edge."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges.sort(axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return counts


def mesh_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    """Signed enclosed volume (positive for outward-facing triangles)."""
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)
