"""Triangle meshes from Wavefront OBJ and Stanford PLY files.

Only what the renderer uses is read: vertex positions and faces (polygons
split into triangle fans); texture coordinates, normals, materials and other
properties are skipped. PLY files may be ASCII or binary (either byte order).
Both readers return ``vertices (V, 3)`` float64 and ``faces (F, 3)`` int64
NumPy arrays, and raise ``ValueError`` naming the file and line or element on
malformed input. Not about transforms or validation of the geometry (the
scene loader does that).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["read_mesh", "read_obj", "read_ply"]


def _fans(polys, where):
    """Triangles ``(F, 3)`` from polygons (lists of vertex indices) as fans around the first."""
    tris = [(p[0], p[i], p[i + 1]) for p in polys for i in range(1, len(p) - 1)]
    if not tris:
        raise ValueError(f"{where}: no faces")
    return np.asarray(tris, dtype=np.int64)


def read_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of a Wavefront OBJ file (``v`` and ``f`` records)."""
    path = Path(path)
    verts, polys = [], []
    for no, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if parts[0] == "v":
            try:
                verts.append([float(x) for x in parts[1:4]])
            except ValueError:
                raise ValueError(f"{path}:{no}: bad vertex {line.strip()!r}") from None
            if len(verts[-1]) != 3:
                raise ValueError(f"{path}:{no}: a vertex needs 3 coordinates")
        elif parts[0] == "f":
            idx = []
            for tok in parts[1:]:
                try:
                    i = int(tok.split("/")[0])       # "v", "v/vt", "v//vn", "v/vt/vn"
                except ValueError:
                    raise ValueError(f"{path}:{no}: bad face index {tok!r}") from None
                i = i - 1 if i > 0 else len(verts) + i   # 1-based; negative counts back
                if not 0 <= i < len(verts):
                    raise ValueError(f"{path}:{no}: face index {tok!r} out of range")
                idx.append(i)
            if len(idx) < 3:
                raise ValueError(f"{path}:{no}: a face needs at least 3 vertices")
            polys.append(idx)
    if not verts:
        raise ValueError(f"{path}: no vertices")
    return np.asarray(verts, dtype=np.float64), _fans(polys, str(path))


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4",
              "double": "f8", "float64": "f8"}


def _ply_header(data: bytes, path):
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    body = data.index(b"\n", end) + 1
    fmt, elements = None, []
    for line in data[:end].decode("ascii", "replace").splitlines()[1:]:
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "format":
            fmt = w[1]
        elif w[0] == "element":
            elements.append((w[1], int(w[2]), []))
        elif w[0] == "property":
            if not elements:
                raise ValueError(f"{path}: property before any element")
            if w[1] == "list":
                elements[-1][2].append((w[4], "list", _PLY_TYPES[w[2]], _PLY_TYPES[w[3]]))
            else:
                if w[1] not in _PLY_TYPES:
                    raise ValueError(f"{path}: unknown property type {w[1]!r}")
                elements[-1][2].append((w[2], _PLY_TYPES[w[1]], None, None))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"{path}: unsupported PLY format {fmt!r}")
    return fmt, elements, body


def read_ply(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (``x, y, z``) and triangles (``vertex_indices``) of a PLY file."""
    path = Path(path)
    data = path.read_bytes()
    fmt, elements, body = _ply_header(data, path)
    verts = faces = None
    if fmt == "ascii":
        tokens = data[body:].split()
        at = 0
        for name, n, props in elements:
            rows = []
            for _ in range(n):
                row = []
                for _, kind, _, _ in props:
                    if kind == "list":
                        k = int(tokens[at])
                        row.append([int(x) for x in tokens[at + 1:at + 1 + k]])
                        at += 1 + k
                    else:
                        row.append(float(tokens[at]))
                        at += 1
                rows.append(row)
            names = [p[0] for p in props]
            if name == "vertex":
                verts = np.asarray([[r[names.index(c)] for c in "xyz"] for r in rows], dtype=np.float64)
            elif name == "face":
                li = next(i for i, p in enumerate(props) if p[1] == "list")
                faces = _fans([r[li] for r in rows], str(path))
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        at = body
        for name, n, props in elements:
            if all(kind != "list" for _, kind, _, _ in props):
                dt = np.dtype([(p, order + kind) for p, kind, _, _ in props])
                rec = np.frombuffer(data, dt, n, at)
                at += n * dt.itemsize
                if name == "vertex":
                    verts = np.stack([rec[c].astype(np.float64) for c in "xyz"], 1)
                continue
            if len(props) != 1:
                raise ValueError(f"{path}: element {name!r}: only a single list property is supported")
            _, _, ct, it = props[0]
            cdt, idt = np.dtype(order + ct), np.dtype(order + it)
            k = int(np.frombuffer(data, cdt, 1, at)[0]) if n else 0
            # Fast path: every polygon has the first one's vertex count (checked).
            rec = np.frombuffer(data, np.dtype([("k", cdt), ("i", idt, (k,))]), n, at) if n else None
            if rec is not None and (rec["k"] == k).all():
                polys = rec["i"].astype(np.int64)
                at += rec.nbytes
            else:
                polys = []
                for _ in range(n):
                    kk = int(np.frombuffer(data, cdt, 1, at)[0])
                    polys.append(np.frombuffer(data, idt, kk, at + cdt.itemsize).astype(np.int64))
                    at += cdt.itemsize + kk * idt.itemsize
            if name == "face":
                if isinstance(polys, np.ndarray) and polys.shape[1] == 3:
                    faces = polys
                else:
                    faces = _fans([list(p) for p in polys], str(path))
    if verts is None or faces is None:
        raise ValueError(f"{path}: needs a vertex element (x, y, z) and a face element")
    if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
        raise ValueError(f"{path}: face index out of range [0, {len(verts)})")
    return verts, faces


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """:func:`read_obj` or :func:`read_ply`, by the file's suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".obj":
        return read_obj(path)
    if suffix == ".ply":
        return read_ply(path)
    raise ValueError(f"mesh file {path}: expected .obj or .ply")
