"""Check a mesh or point-cloud file's structure before a reader allocates what its header says.

open3d trusts headers: a PLY holding only a header yields points of uninitialised memory,
and a 70-byte PLY declaring 10^8 vertices allocates gigabytes before failing. ``check_file``
compares what the header declares with the bytes really there, so the reader's memory is
bounded by the file's size and a truncated file is a clear ``SimError``:

- PLY: ``element`` counts × row sizes (lists counted at their minimum, the count field
  only) ≤ the bytes after ``end_header`` (binary), or ≤ the lines after it (ascii);
- PCD: ``POINTS`` × Σ SIZE·COUNT ≤ the bytes after ``DATA binary`` (or lines after
  ``DATA ascii``; the compressed sizes of ``binary_compressed``);
- binary STL: 84 + 50 × triangle count bytes;
- every format: not empty.
"""

from __future__ import annotations

import struct
from pathlib import Path

from sim_backend.errors import SimError

HEADER_MAX_BYTES = 65536
_PLY_SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
              "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def check_file(path: str | Path) -> None:
    """``SimError`` naming ``path`` unless its body holds what its header declares (see above)."""
    path = Path(path)
    if not path.is_file():
        raise SimError(f"{path} does not exist or is not a file")
    size = path.stat().st_size
    if size == 0:
        raise SimError(f"{path} is empty")
    suffix = path.suffix.lower()
    if suffix == ".ply":
        _check_ply(path, size)
    elif suffix == ".pcd":
        _check_pcd(path, size)
    elif suffix == ".stl":
        _check_stl(path, size)


def _header(path: Path, end: bytes, what: str) -> tuple[bytes, int]:
    """(header text, its length in bytes including the ``end`` line)."""
    with open(path, "rb") as f:
        head = f.read(HEADER_MAX_BYTES)
    at = head.find(end)
    if at < 0:
        raise SimError(f"{path}: no '{end.decode().strip()}' in the first {HEADER_MAX_BYTES} bytes: not a {what} file")
    nl = head.find(b"\n", at)
    if nl < 0:
        nl = len(head) - 1
    return head[: nl + 1], nl + 1


def _count_lines(path: Path, offset: int) -> int:
    """Lines after byte ``offset`` (read in blocks: bounded memory)."""
    n, last = 0, b"\n"
    with open(path, "rb") as f:
        f.seek(offset)
        while block := f.read(1 << 20):
            n += block.count(b"\n")
            last = block[-1:]
    return n + (last != b"\n")


def _declared(path: Path, what: str, needed: int, body: int, unit: str) -> None:
    if needed > body:
        raise SimError(f"{path}: the header declares {what} ({needed} {unit}) but the file has only {body} {unit} "
                       "after it: truncated or corrupt; export it again")


def _check_ply(path: Path, size: int) -> None:
    header, n = _header(path, b"end_header", "PLY")
    lines = header.decode("ascii", "replace").splitlines()
    if not lines or lines[0].strip() != "ply":
        raise SimError(f"{path}: does not start with 'ply': not a PLY file")
    fmt, elements = "", []  # elements: [name, count, fixed row bytes]
    for line in lines[1:]:
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == "format":
                fmt = parts[1]
            elif parts[0] == "element":
                elements.append([parts[1], int(parts[2]), 0])
            elif parts[0] == "property" and elements:
                typ = parts[2] if parts[1] == "list" else parts[1]  # a list counts its count field only
                elements[-1][2] += _PLY_SIZES[typ]
        except (IndexError, ValueError, KeyError):
            raise SimError(f"{path}: malformed PLY header line {line.strip()!r}") from None
    if any(count < 0 for _, count, _ in elements):
        raise SimError(f"{path}: negative element count in the PLY header")
    summary = ", ".join(f"{count} {name}" for name, count, _ in elements) or "no elements"
    if fmt == "ascii":
        _declared(path, summary, sum(count for _, count, _ in elements), _count_lines(path, n), "lines")
    elif fmt in ("binary_little_endian", "binary_big_endian"):
        _declared(path, summary, sum(count * row for _, count, row in elements), size - n, "bytes")
    else:
        raise SimError(f"{path}: PLY format {fmt!r} unknown; expected ascii, binary_little_endian, binary_big_endian")


def _check_pcd(path: Path, size: int) -> None:
    header, n = _header(path, b"DATA", "PCD")
    fields: dict[str, list[str]] = {}
    for line in header.decode("ascii", "replace").splitlines():
        parts = line.split()
        if parts and not parts[0].startswith("#"):
            fields[parts[0].upper()] = parts[1:]
    try:
        sizes = [int(s) for s in fields.get("SIZE", [])]
        counts = [int(c) for c in fields.get("COUNT", ["1"] * len(sizes))]
        points = int(fields["POINTS"][0]) if "POINTS" in fields else int(fields["WIDTH"][0]) * int(fields["HEIGHT"][0])
        data = fields["DATA"][0].lower()
    except (KeyError, IndexError, ValueError):
        raise SimError(f"{path}: malformed PCD header (needs SIZE, POINTS or WIDTH/HEIGHT, DATA)") from None
    if points < 0:
        raise SimError(f"{path}: negative POINTS in the PCD header")
    if data == "ascii":
        _declared(path, f"{points} points", points, _count_lines(path, n), "lines")
    elif data == "binary":
        _declared(path, f"{points} points", points * sum(s * c for s, c in zip(sizes, counts)), size - n, "bytes")
    elif data == "binary_compressed":
        with open(path, "rb") as f:
            f.seek(n)
            sizes_raw = f.read(8)
        if len(sizes_raw) < 8:
            raise SimError(f"{path}: binary_compressed PCD without its size fields: truncated")
        compressed, _ = struct.unpack("<II", sizes_raw)
        _declared(path, f"{points} points compressed", compressed, size - n - 8, "bytes")
    else:
        raise SimError(f"{path}: PCD DATA {data!r} unknown; expected ascii, binary, binary_compressed")


def _check_stl(path: Path, size: int) -> None:
    with open(path, "rb") as f:
        start = f.read(HEADER_MAX_BYTES)
    head = start[:84]
    if head.lstrip().startswith(b"solid") and b"facet" in start:
        return  # ascii STL
    if len(head) < 84:
        raise SimError(f"{path}: {size} bytes: too short for a binary STL (84-byte header)")
    (triangles,) = struct.unpack("<I", head[80:84])
    _declared(path, f"{triangles} triangles", 84 + 50 * triangles, size, "bytes")
