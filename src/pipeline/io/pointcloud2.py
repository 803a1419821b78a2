"""The ``sensor_msgs/msg/PointCloud2`` codec: x, y, z in metres, pure numpy, no ROS install.

A PointCloud2 is a ``height x width`` grid of points, each ``point_step`` bytes, each row
``row_step`` bytes (``row_step >= width * point_step``: rows may be padded). ``fields`` names
where each value lies in a point (``offset``), its type (``datatype``) and byte order
(``is_bigendian``). :func:`decode_xyz` reads ``x``, ``y``, ``z`` from whatever layout the message
declares and ignores every other field; :func:`encode_xyz` builds messages in several layouts
so that the decoder, and every reader of recordings, can be tested against them.

Messages are the objects that ``rosbags`` deserialises (or builds, for writing): attributes
``header, height, width, fields, is_bigendian, point_step, row_step, data, is_dense``, with
``data`` a ``uint8`` numpy array.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from pipeline.types import FloatArray

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
POINTFIELD = "sensor_msgs/msg/PointField"
HEADER = "std_msgs/msg/Header"
TIME = "builtin_interfaces/msg/Time"

INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
_NUMPY_CODE = {
    INT8: "i1",
    UINT8: "u1",
    INT16: "i2",
    UINT16: "u2",
    INT32: "i4",
    UINT32: "u4",
    FLOAT32: "f4",
    FLOAT64: "f8",
}
"""``sensor_msgs/msg/PointField`` datatype constants -> numpy type codes (without byte order)."""

_FILL_BYTE = 0x41
"""Padding and unused bytes of encoded clouds hold this byte, not zeros: as float32 it reads as
12.08, a plausible coordinate, so a decoder that reads padding gives wrong points, not NaN
points that would be dropped unnoticed."""


def stamp_to_ns(stamp: Any) -> int:
    """``builtin_interfaces/msg/Time`` (``sec``, ``nanosec``) -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def make_header(typestore: Any, stamp_ns: int, frame_id: str) -> Any:
    """A ``std_msgs/msg/Header`` of ``typestore`` (ROS 1 headers also get ``seq = 0``)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    stamp = typestore.types[TIME](sec=sec, nanosec=nanosec)
    header_cls = typestore.types[HEADER]
    if "seq" in header_cls.__dataclass_fields__:
        return header_cls(seq=0, stamp=stamp, frame_id=frame_id)
    return header_cls(stamp=stamp, frame_id=frame_id)


def decode_xyz(msg: Any) -> FloatArray:
    """The finite points of a PointCloud2 message.

    Parameters
    ----------
    msg : sensor_msgs/msg/PointCloud2
        Fields ``x``, ``y``, ``z`` of any datatype, at any offsets, in either byte order;
        organised (``height > 1``, rows possibly padded) or not.

    Returns
    -------
    points : (N, 3) float
        In the message's units (metres), row-major order, with every point that has a NaN
        or infinite x, y or z dropped.

    Raises
    ------
    ValueError
        With a short reason when the message cannot be decoded: a missing field, an
        unsupported datatype, a field outside the point, a data size that does not match
        the declared layout.
    """
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    order = ">" if msg.is_bigendian else "<"
    fields = {f.name: f for f in msg.fields}
    layout = []
    for name in ("x", "y", "z"):
        if name not in fields:
            raise ValueError(f"no '{name}' field")
        field = fields[name]
        code = _NUMPY_CODE.get(int(field.datatype))
        if code is None:
            raise ValueError(f"unsupported datatype {field.datatype} for field '{name}'")
        dtype = np.dtype(order + code)
        offset = int(field.offset)
        if offset < 0 or offset + dtype.itemsize > point_step:
            raise ValueError(
                f"field '{name}' at offset {offset} ({dtype.itemsize} bytes) does not fit "
                f"a point of {point_step} bytes"
            )
        layout.append((offset, dtype))
    if row_step < width * point_step:
        raise ValueError(f"row_step {row_step} is less than width {width} x point_step {point_step}")
    raw = msg.data
    if isinstance(raw, bytes | bytearray | memoryview):
        raw = np.frombuffer(raw, dtype=np.uint8)
    data = np.ascontiguousarray(raw, dtype=np.uint8).reshape(-1)
    expected = row_step * height
    if data.size != expected:
        raise ValueError(
            f"data holds {data.size} bytes, expected {expected} for {width} x {height} points "
            f"of {point_step} bytes"
        )
    if width * height == 0:
        return np.empty((0, 3), dtype=np.float64)
    columns = [
        np.ndarray((height, width), dtype=dtype, buffer=data, offset=offset, strides=(row_step, point_step))
        for offset, dtype in layout
    ]
    points = np.stack([c.reshape(-1).astype(np.float64) for c in columns], axis=1)
    return points[np.isfinite(points).all(axis=1)]


def _layout(
    dtype: Literal["float32", "float64"], extra_fields: bool
) -> tuple[list[tuple[str, int, int]], int]:
    """Fields ``(name, offset, datatype)`` and the point step of an encoded cloud.

    Plain: x, y, z packed from offset 0. With ``extra_fields``: a UINT8 ``ring`` first, so that
    x, y, z lie at odd offsets, an ``intensity`` FLOAT32 between y and z, three bytes of
    padding, an ``rgb`` UINT32, and four more bytes of padding at the end of the point.
    """
    size = 4 if dtype == "float32" else 8
    datatype = FLOAT32 if dtype == "float32" else FLOAT64
    if not extra_fields:
        return [("x", 0, datatype), ("y", size, datatype), ("z", 2 * size, datatype)], 3 * size
    fields = [
        ("ring", 0, UINT8),
        ("x", 1, datatype),
        ("y", 1 + size, datatype),
        ("intensity", 1 + 2 * size, FLOAT32),
        ("z", 5 + 2 * size, datatype),
    ]
    rgb = 5 + 3 * size + 3
    fields.append(("rgb", rgb, UINT32))
    return fields, rgb + 4 + 4


def encode_xyz(
    points_m: FloatArray,
    *,
    stamp_ns: int,
    frame_id: str,
    typestore: Any,
    dtype: Literal["float32", "float64"] = "float32",
    big_endian: bool = False,
    extra_fields: bool = False,
    organized: tuple[int, int] | None = None,
    row_padding: int = 0,
) -> Any:
    """Build a PointCloud2 message of ``typestore``'s classes.

    Parameters
    ----------
    points_m : (N, 3) float
        Points in metres; NaN points are kept as they are (``is_dense`` is then false).
    stamp_ns, frame_id : the header.
    typestore : a ``rosbags`` typestore (ROS 1 or ROS 2).
    dtype : the datatype of x, y and z.
    big_endian : write the values most significant byte first.
    extra_fields : add ``ring``, ``intensity`` and ``rgb`` fields and padding (see ``_layout``),
        so that x, y, z lie at odd offsets.
    organized : ``(height, width)`` with ``height * width == N``: a grid of rows of ``width``
        points (rows of NaN points allowed); None: one row of N points.
    row_padding : bytes of padding after each row (``row_step = width * point_step + row_padding``).

    Returns
    -------
    msg : sensor_msgs/msg/PointCloud2 of ``typestore``
    """
    pts = np.asarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    if dtype not in ("float32", "float64"):
        raise ValueError(f"dtype must be 'float32' or 'float64', got {dtype!r}")
    height, width = (1, len(pts)) if organized is None else (int(organized[0]), int(organized[1]))
    if height * width != len(pts):
        raise ValueError(f"organized {height} x {width} does not hold {len(pts)} points")
    if row_padding < 0:
        raise ValueError(f"row_padding must be >= 0, got {row_padding}")
    fields, point_step = _layout(dtype, extra_fields)
    row_step = width * point_step + row_padding
    data = np.full(row_step * height, _FILL_BYTE, dtype=np.uint8)
    order = ">" if big_endian else "<"
    grid = pts.reshape(height, width, 3)
    index = np.arange(height * width, dtype=np.float64).reshape(height, width)
    for name, offset, datatype in fields if len(pts) else ():
        ftype = np.dtype(order + _NUMPY_CODE[datatype])
        view = np.ndarray(
            (height, width), dtype=ftype, buffer=data, offset=offset, strides=(row_step, point_step)
        )
        if name in ("x", "y", "z"):
            view[...] = grid[:, :, "xyz".index(name)]
        else:  # values that differ from point to point, so that a misread field shows
            view[...] = (index * 7 + offset) % (255 if datatype == UINT8 else 1e6)
    field_cls = typestore.types[POINTFIELD]
    return typestore.types[POINTCLOUD2](
        header=make_header(typestore, stamp_ns, frame_id),
        height=height,
        width=width,
        fields=[field_cls(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
        is_bigendian=big_endian,
        point_step=point_step,
        row_step=row_step,
        data=data,
        is_dense=bool(np.isfinite(pts).all()),
    )
