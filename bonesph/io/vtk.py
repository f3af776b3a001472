"""VTK XML PolyData (.vtp) for particles, and ParaView .pvd time indices.

Points become vertices; point arrays are written base64-encoded ("binary" format, UInt32
headers, little-endian), which ParaView, VisIt and meshio read.
"""

from __future__ import annotations

import base64
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from bonesph.io.atomic import atomic_path

__all__ = ["write_vtp", "read_vtp", "write_pvd"]

_VTK_TYPES = {
    np.dtype(np.float32): "Float32", np.dtype(np.float64): "Float64",
    np.dtype(np.int8): "Int8", np.dtype(np.uint8): "UInt8",
    np.dtype(np.int32): "Int32", np.dtype(np.uint32): "UInt32",
    np.dtype(np.int64): "Int64", np.dtype(np.uint64): "UInt64",
}
_NP_TYPES = {v: k for k, v in _VTK_TYPES.items()}


def _encode(a: np.ndarray) -> str:
    raw = np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
    return base64.b64encode(np.uint32(len(raw)).tobytes() + raw).decode("ascii")


def _data_array(name: str, a: np.ndarray) -> str:
    a = np.asarray(a)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    if a.dtype not in _VTK_TYPES:
        a = a.astype(np.float64)
    ncomp = 1 if a.ndim == 1 else int(np.prod(a.shape[1:]))
    return (f'<DataArray type="{_VTK_TYPES[a.dtype]}" Name={quoteattr(name)} '
            f'NumberOfComponents="{ncomp}" format="binary">{_encode(a.reshape(a.shape[0], -1))}</DataArray>')


def write_vtp(path: str | Path, positions: np.ndarray, point_data: dict[str, np.ndarray] | None = None) -> Path:
    """Write particles as a .vtp file, atomically.

    Args:
        path: output file.
        positions: particle centres [mm], shape (n, 3).
        point_data: name -> array of shape (n,) or (n, k) (vectors, or (n, 3, 3) tensors,
            flattened row-major to 9 components as ParaView expects).
    """
    positions = np.asarray(positions, dtype=np.float64)
    n = positions.shape[0]
    conn = np.arange(n, dtype=np.int64)
    arrays = "".join(_data_array(k, v) for k, v in (point_data or {}).items())
    xml = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt32">\n'
        "<PolyData>\n"
        f'<Piece NumberOfPoints="{n}" NumberOfVerts="{n}" NumberOfLines="0" NumberOfStrips="0" NumberOfPolys="0">\n'
        f"<PointData>{arrays}</PointData>\n"
        f"<Points>{_data_array('Points', positions)}</Points>\n"
        f"<Verts>{_data_array('connectivity', conn)}{_data_array('offsets', conn + 1)}</Verts>\n"
        "</Piece>\n</PolyData>\n</VTKFile>\n"
    )
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(xml)
    return path


def read_vtp(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read a .vtp written by :func:`write_vtp` (points and point arrays), for checks."""
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    piece = root.find("PolyData/Piece")

    def decode(el):
        raw = base64.b64decode(el.text)
        nbytes = int(np.frombuffer(raw[:4], "<u4")[0])
        a = np.frombuffer(raw[4:4 + nbytes], _NP_TYPES[el.get("type")].newbyteorder("<"))
        k = int(el.get("NumberOfComponents", "1"))
        return a.reshape(-1, k) if k > 1 else a

    pts = decode(piece.find("Points/DataArray"))
    data = {el.get("Name"): decode(el) for el in piece.findall("PointData/DataArray")}
    return pts, data


def write_pvd(path: str | Path, entries: list[tuple[float, str]]) -> Path:
    """Write a ParaView collection: (time, relative .vtp path) pairs."""
    rows = "".join(f'<DataSet timestep="{t:.9g}" part="0" file={quoteattr(f)}/>\n' for t, f in entries)
    xml = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="1.0" byte_order="LittleEndian">\n'
           f"<Collection>\n{rows}</Collection>\n</VTKFile>\n")
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(xml)
    return path
