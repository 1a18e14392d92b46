"""Reader (and a small writer) for PCL's PCD point cloud files: ``DATA ascii``, ``binary`` and ``binary_compressed``.

Format: PCL's "The PCD (Point Cloud Data) file format" (v0.7). A text header (``VERSION``, ``FIELDS``, ``SIZE``,
``TYPE``, ``COUNT``, ``WIDTH``, ``HEIGHT``, ``VIEWPOINT``, ``POINTS``, ``DATA``) is followed by the data:

* ``ascii``: one point per line;
* ``binary``: the points as packed little-endian records (array of structures);
* ``binary_compressed``: ``uint32 compressed_size, uint32 uncompressed_size`` then an LZF block (Marc Lehmann's
  liblzf format) that decompresses to the fields one after another (structure of arrays).

Organized clouds (``HEIGHT > 1``) keep their image layout: :meth:`PCDCloud.xyz` returns ``(H, W, 3)``.
Unmatched stereo pixels are NaN, as PCL writes them. Coordinates are whatever the file holds (metres in PCL).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robots.io import atomic_write_bytes

__all__ = ["PCDCloud", "lzf_decompress", "read_pcd", "write_pcd"]

_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8",
          ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8"}  # fmt: skip


@dataclass(frozen=True)
class PCDCloud:
    """A PCD cloud: ``fields`` maps each field name to an (H*W,) or (H*W, COUNT) array, file order kept."""

    fields: dict[str, NDArray]
    width: int
    height: int
    viewpoint: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    data: str = "ascii"

    @property
    def organized(self) -> bool:
        return self.height > 1

    def xyz(self) -> NDArray[np.float64]:
        """Points as float64, (H, W, 3) for an organized cloud, else (N, 3)."""
        missing = [k for k in "xyz" if k not in self.fields]
        if missing:
            raise ValueError(f"the cloud has no field(s) {missing}; fields are {list(self.fields)}")
        P = np.column_stack([self.fields[k].astype(np.float64).reshape(-1) for k in "xyz"])
        return P.reshape(self.height, self.width, 3) if self.organized else P

    def normals(self) -> NDArray[np.float64] | None:
        """Normals (``normal_x/y/z`` fields) shaped like :meth:`xyz`, or None when absent."""
        names = ("normal_x", "normal_y", "normal_z")
        if not all(k in self.fields for k in names):
            return None
        Nrm = np.column_stack([self.fields[k].astype(np.float64).reshape(-1) for k in names])
        return Nrm.reshape(self.height, self.width, 3) if self.organized else Nrm


def lzf_decompress(data: bytes, expected_size: int) -> bytes:
    """Decode one liblzf block (the format of ``lzf_compress``); raises ``ValueError`` on corrupt input.

    Each control byte ``c`` starts either a literal run (``c < 32``: copy the next ``c + 1`` bytes) or a back
    reference (length ``(c >> 5) + 2``, plus an extra byte when ``c >> 5 == 7``; offset ``((c & 31) << 8) + next + 1``
    bytes back into the output, which may overlap what is being written).
    """
    src = memoryview(data)
    out = bytearray()
    ip, n = 0, len(src)
    while ip < n:
        ctrl = src[ip]
        ip += 1
        if ctrl < 32:
            length = ctrl + 1
            if ip + length > n:
                raise ValueError("corrupt LZF data: literal run past the end of the input")
            out += src[ip : ip + length]
            ip += length
            continue
        length = ctrl >> 5
        if length == 7:
            if ip >= n:
                raise ValueError("corrupt LZF data: truncated back reference")
            length += src[ip]
            ip += 1
        if ip >= n:
            raise ValueError("corrupt LZF data: truncated back reference")
        ref = len(out) - ((ctrl & 0x1F) << 8) - src[ip] - 1
        ip += 1
        length += 2
        if ref < 0:
            raise ValueError("corrupt LZF data: back reference before the start of the output")
        end = ref + length
        if end <= len(out):
            out += out[ref:end]
        else:  # overlapping copy: the referenced span repeats
            chunk = bytes(out[ref:])
            out += (chunk * (length // len(chunk) + 1))[:length]
    if len(out) != expected_size:
        raise ValueError(f"corrupt LZF data: decoded {len(out)} bytes, header says {expected_size}")
    return bytes(out)


def _parse_header(f) -> tuple[dict[str, list[str]], int]:
    header: dict[str, list[str]] = {}
    while True:
        line = f.readline()
        if not line:
            raise ValueError("not a PCD file: the header has no DATA line")
        text = line.decode("ascii", errors="replace").strip()
        if not text or text.startswith("#"):
            continue
        key, *vals = text.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            return header, f.tell()


def read_pcd(path: str | os.PathLike) -> PCDCloud:
    """Read a PCD file (ascii, binary or binary_compressed) into a :class:`PCDCloud`.

    Raises ``ValueError`` naming the file: a missing or malformed header (negative sizes, ``POINTS`` other than
    ``WIDTH * HEIGHT``), an unsupported type, or data shorter than the header says (a truncated file).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such PCD file")
    with path.open("rb") as f:
        try:
            header, offset = _parse_header(f)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
        body = f.read()
    try:
        names = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(names))]
        width, height = int(header["WIDTH"][0]), int(header.get("HEIGHT", ["1"])[0])
        kind = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as e:
        raise ValueError(f"{path}: malformed PCD header ({e}); need FIELDS, SIZE, TYPE, WIDTH, DATA") from e
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise ValueError(f"{path}: FIELDS/SIZE/TYPE/COUNT lengths differ in the header")
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"{path}: FIELDS must name each field once, got {names}")
    if width < 0 or height < 1 or any(c < 1 for c in counts):
        raise ValueError(f"{path}: WIDTH {width} / HEIGHT {height} / COUNT {counts}: need WIDTH >= 0, HEIGHT >= 1 "
                         "and each COUNT >= 1")  # fmt: skip
    try:
        n = int(header.get("POINTS", [str(width * height)])[0])
    except ValueError:
        raise ValueError(f"{path}: POINTS {header['POINTS']} is not a number") from None
    if n != width * height:
        raise ValueError(f"{path}: POINTS {n} != WIDTH*HEIGHT {width * height}")
    dtypes = []
    for name, s, t, c in zip(names, sizes, types, counts, strict=True):
        if (t.upper(), s) not in _TYPES:
            raise ValueError(f"{path}: unsupported field {name!r} TYPE {t} SIZE {s}")
        dtypes.append((name, np.dtype(_TYPES[(t.upper(), s)]), c))
    fields: dict[str, NDArray] = {}
    if kind == "ascii":
        rows = body.decode("ascii", errors="replace").split()
        vals = np.array(rows, dtype=object)
        total = sum(c for *_, c in dtypes)
        if vals.size < n * total:
            raise ValueError(f"{path}: ascii data holds {vals.size} values, expected {n * total}")
        table = vals[: n * total].reshape(n, total)
        col = 0
        for name, dt, c in dtypes:
            try:
                arr = table[:, col : col + c].astype(np.float64 if dt.kind == "f" else np.int64).astype(dt)
            except (ValueError, OverflowError) as e:
                raise ValueError(f"{path}: field {name!r} holds a value that is not a {dt} number ({e})") from None
            fields[name] = arr[:, 0] if c == 1 else arr
            col += c
    elif kind == "binary":
        rec = np.dtype([(name, dt, (c,)) if c > 1 else (name, dt) for name, dt, c in dtypes])
        if len(body) < n * rec.itemsize:
            raise ValueError(f"{path}: binary data has {len(body)} bytes, expected {n * rec.itemsize}")
        arr = np.frombuffer(body, dtype=rec, count=n)
        fields = {name: np.array(arr[name]) for name, _, _ in dtypes}
    elif kind == "binary_compressed":
        if len(body) < 8:
            raise ValueError(f"{path}: binary_compressed data is shorter than its 8-byte size header")
        csize, usize = np.frombuffer(body[:8], dtype="<u4")
        need = n * sum(c * dt.itemsize for _, dt, c in dtypes)
        if int(usize) != need or len(body) < 8 + int(csize):
            raise ValueError(f"{path}: binary_compressed sizes ({csize} compressed, {usize} uncompressed, "
                             f"{len(body) - 8} bytes present) do not match {n} points of the header ({need} bytes): "
                             "truncated or damaged")  # fmt: skip
        try:
            raw = lzf_decompress(body[8 : 8 + int(csize)], int(usize))
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
        pos = 0
        for name, dt, c in dtypes:
            nbytes = n * c * dt.itemsize
            arr = np.frombuffer(raw, dtype=dt, count=n * c, offset=pos).copy()
            fields[name] = arr if c == 1 else arr.reshape(n, c)
            pos += nbytes
    else:
        raise ValueError(f"{path}: unsupported DATA {kind!r} (ascii, binary, binary_compressed)")
    try:
        vp = tuple(float(v) for v in header.get("VIEWPOINT", [0, 0, 0, 1, 0, 0, 0]))
    except ValueError:
        raise ValueError(f"{path}: VIEWPOINT {header['VIEWPOINT']} is not 7 numbers") from None
    if len(vp) != 7:
        raise ValueError(f"{path}: VIEWPOINT needs 7 numbers (tx ty tz qw qx qy qz), got {len(vp)}")
    return PCDCloud(fields, width, height, vp, kind)


def write_pcd(path: str | os.PathLike, cloud: PCDCloud, data: str = "binary") -> None:
    """Write ``cloud`` as ``ascii`` or ``binary`` PCD (atomically: temp file + rename)."""
    if data not in ("ascii", "binary"):
        raise ValueError(f"data must be 'ascii' or 'binary', got {data!r}")
    inv = {np.dtype(v): k for k, v in _TYPES.items()}
    names, sizes, types, counts, cols = [], [], [], [], []
    for name, arr in cloud.fields.items():
        arr = np.asarray(arr)
        t, s = inv[arr.dtype.newbyteorder("<") if arr.dtype.itemsize > 1 else arr.dtype]
        names.append(name)
        sizes.append(str(s))
        types.append(t)
        counts.append(str(1 if arr.ndim == 1 else arr.shape[1]))
        cols.append(arr.reshape(len(arr), -1))
    n = cloud.width * cloud.height
    head = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(names)}\nSIZE {' '.join(sizes)}\nTYPE {' '.join(types)}\nCOUNT {' '.join(counts)}\n"
        f"WIDTH {cloud.width}\nHEIGHT {cloud.height}\nVIEWPOINT {' '.join(str(v) for v in cloud.viewpoint)}\n"
        f"POINTS {n}\nDATA {data}\n"
    )
    if data == "ascii":
        body = "".join(" ".join(" ".join(repr(v.item()) for v in c[i]) for c in cols) + "\n" for i in range(n))
        payload = body.encode("ascii")
    else:
        rec = np.dtype([(nm, c.dtype, (c.shape[1],)) if c.shape[1] > 1 else (nm, c.dtype)
                        for nm, c in zip(names, cols, strict=True)])  # fmt: skip
        out = np.empty(n, dtype=rec)
        for nm, c in zip(names, cols, strict=True):
            out[nm] = c if c.shape[1] > 1 else c[:, 0]
        payload = out.tobytes()
    atomic_write_bytes(path, head.encode("ascii") + payload)
