"""Shrink binary STL meshes by vertex clustering (how the packaged OpenManipulator-P meshes were made).

The packaged robot descriptions keep meshes only for the viewer (kinematics never reads
them) and must stay small. This one-off tool snaps every vertex to a grid of
``cell_mm`` (mesh units; the ROBOTIS meshes are in millimetres), replaces each occupied
cell by the mean of its vertices, drops triangles that collapse, and writes a binary STL.

Usage::

    python -m grasplog.robots._simplify_meshes SRC_DIR DST_DIR [CELL_MM]
"""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt

__all__ = ["cluster_triangles", "read_binary_stl", "write_binary_stl"]

_TRIANGLE = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])


def read_binary_stl(path: Path) -> npt.NDArray[np.float64]:
    """The triangles of a binary STL as an N×3×3 array (mesh units)."""
    data = path.read_bytes()
    (count,) = struct.unpack_from("<I", data, 80)
    if len(data) != 84 + 50 * count:
        msg = f"{path} is not a binary STL: {len(data)} bytes for {count} triangles; convert ASCII STL first"
        raise ValueError(msg)
    triangles = np.frombuffer(data, dtype=_TRIANGLE, count=count, offset=84)
    return triangles["vertices"].astype(np.float64)


def cluster_triangles(triangles: npt.NDArray[np.float64], *, cell: float) -> npt.NDArray[np.float64]:
    """Vertex clustering on a grid of ``cell`` (mesh units); degenerate and repeated faces dropped."""
    vertices = triangles.reshape(-1, 3)
    keys = np.floor(vertices / cell).astype(np.int64)
    unique_keys, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(unique_keys), 3))
    np.add.at(sums, inverse, vertices)
    representatives = sums / np.bincount(inverse)[:, None]
    faces = inverse.reshape(-1, 3)
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[keep]
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    result: npt.NDArray[np.float64] = representatives[faces[np.sort(first)]]
    return result


def write_binary_stl(path: Path, triangles: npt.NDArray[np.float64], *, header: bytes = b"") -> None:
    """Write N×3×3 triangles as a binary STL with face normals."""
    out = np.zeros(len(triangles), dtype=_TRIANGLE)
    edge1 = triangles[:, 1] - triangles[:, 0]
    edge2 = triangles[:, 2] - triangles[:, 0]
    normals = np.cross(edge1, edge2)
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    out["normal"] = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
    out["vertices"] = triangles
    path.write_bytes(header[:80].ljust(80, b" ") + struct.pack("<I", len(out)) + out.tobytes())


def main(argv: list[str]) -> int:
    src, dst = Path(argv[0]), Path(argv[1])
    cell = float(argv[2]) if len(argv) > 2 else 2.0
    dst.mkdir(parents=True, exist_ok=True)
    for path in sorted(src.glob("*.stl")):
        simplified = cluster_triangles(read_binary_stl(path), cell=cell)
        write_binary_stl(
            dst / path.name, simplified, header=f"grasplog: {path.name} clustered at {cell}".encode()
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
