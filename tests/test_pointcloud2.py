"""The PointCloud2 codec: hand-built byte layouts with known answers, and encode/decode round trips."""

from __future__ import annotations

import dataclasses
import struct
from types import SimpleNamespace

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from pipeline.io.pointcloud2 import FLOAT32, FLOAT64, INT16, UINT8, decode_xyz, encode_xyz

ROS2 = get_typestore(Stores.LATEST)
ROS1 = get_typestore(Stores.ROS1_NOETIC)


def field(name: str, offset: int, datatype: int) -> SimpleNamespace:
    return SimpleNamespace(name=name, offset=offset, datatype=datatype, count=1)


def cloud(fields, data: bytes, *, width: int, height: int = 1, point_step: int, row_step: int, big=False):
    """A message as rosbags deserialises one: plain attributes, ``data`` a uint8 array."""
    return SimpleNamespace(
        header=SimpleNamespace(frame_id="workpiece"),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=big,
        point_step=point_step,
        row_step=row_step,
        data=np.frombuffer(data, dtype=np.uint8),
        is_dense=False,
    )


def test_decode_hand_built_layout() -> None:
    """x, y FLOAT32 and z FLOAT64 behind an intensity field, little-endian, with a NaN and an inf point."""
    # point: intensity f32 @0, x f32 @4, y f32 @8, 4 bytes padding, z f64 @16 -> 24 bytes
    rows = [(0.5, 1.0, 2.0, 3.0), (7.0, -1.5, 0.25, 1e-3), (1.0, np.nan, 0.0, 0.0), (1.0, 0.0, 0.0, np.inf)]
    data = b"".join(struct.pack("<fffxxxxd", i, x, y, z) for i, x, y, z in rows)
    fields = [
        field("intensity", 0, FLOAT32),
        field("x", 4, FLOAT32),
        field("y", 8, FLOAT32),
        field("z", 16, FLOAT64),
    ]
    points = decode_xyz(cloud(fields, data, width=4, point_step=24, row_step=96))
    assert points.dtype == np.float64
    np.testing.assert_array_equal(points, [[1.0, 2.0, 3.0], [-1.5, 0.25, 1e-3]])


def test_decode_hand_built_big_endian_int16() -> None:
    """Integer fields in big-endian order, at offsets out of x, y, z order."""
    data = b"".join(struct.pack(">hhhB", z, x, y, 9) for x, y, z in [(1, -2, 300), (-32768, 0, 32767)])
    fields = [field("z", 0, INT16), field("x", 2, INT16), field("y", 4, INT16), field("ring", 6, UINT8)]
    msg = cloud(fields, data, width=2, point_step=7, row_step=14, big=True)
    np.testing.assert_array_equal(decode_xyz(msg), [[1, -2, 300], [-32768, 0, 32767]])
    msg.data = data  # plain bytes decode alike
    np.testing.assert_array_equal(decode_xyz(msg), [[1, -2, 300], [-32768, 0, 32767]])


def test_decode_hand_built_organised_with_row_padding() -> None:
    """2 x 3 grid, rows padded by 5 bytes of 0x41 (12.08 as float32); a NaN row is dropped."""
    grid = [[(0.0, 0.0, 1.0), (1.0, 0.0, 1.0), (2.0, 0.0, 1.0)], [(np.nan, np.nan, np.nan)] * 3]
    data = b"".join(b"".join(struct.pack("<fff", *p) for p in row) + b"A" * 5 for row in grid)
    fields = [field("x", 0, FLOAT32), field("y", 4, FLOAT32), field("z", 8, FLOAT32)]
    points = decode_xyz(cloud(fields, data, width=3, height=2, point_step=12, row_step=41))
    np.testing.assert_array_equal(points, [[0, 0, 1], [1, 0, 1], [2, 0, 1]])


@pytest.mark.parametrize("typestore", [ROS2, ROS1], ids=["ros2", "ros1"])
@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("big_endian", [False, True], ids=["le", "be"])
@pytest.mark.parametrize("extra_fields", [False, True], ids=["xyz", "extra"])
def test_round_trip(typestore, dtype, big_endian, extra_fields) -> None:
    rng = np.random.default_rng(3)
    points = rng.uniform(-0.05, 0.05, (40, 3))
    msg = encode_xyz(
        points,
        stamp_ns=1_500_000_123,
        frame_id="workpiece",
        typestore=typestore,
        dtype=dtype,
        big_endian=big_endian,
        extra_fields=extra_fields,
    )
    assert msg.__msgtype__ == "sensor_msgs/msg/PointCloud2"
    assert msg.data.dtype == np.uint8
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500_000_123)
    expected = points.astype(np.float32).astype(np.float64) if dtype == "float32" else points
    np.testing.assert_array_equal(decode_xyz(msg), expected)
    # and through the wire format rosbags writes to bags
    if typestore is ROS2:
        wire = typestore.deserialize_cdr(typestore.serialize_cdr(msg, msg.__msgtype__), msg.__msgtype__)
    else:
        wire = typestore.deserialize_ros1(typestore.serialize_ros1(msg, msg.__msgtype__), msg.__msgtype__)
    np.testing.assert_array_equal(decode_xyz(wire), expected)


def test_encoded_layouts_are_what_they_claim() -> None:
    """Big-endian bytes really are big-endian; extra fields put x at an odd offset inside padding."""
    msg = encode_xyz(
        np.array([[1.0, 2.0, 3.0]]),
        stamp_ns=0,
        frame_id="w",
        typestore=ROS2,
        big_endian=True,
        extra_fields=True,
    )
    offsets = {f.name: f.offset for f in msg.fields}
    assert offsets["x"] % 2 == 1
    assert set(offsets) == {"ring", "x", "y", "intensity", "z", "rgb"}
    assert msg.point_step > max(offsets.values()) + 4  # padding after the last field
    raw = msg.data.tobytes()
    assert raw[offsets["x"] : offsets["x"] + 4] == struct.pack(">f", 1.0)
    assert raw[offsets["z"] : offsets["z"] + 4] == struct.pack(">f", 3.0)
    plain = encode_xyz(np.array([[1.0, 2.0, 3.0]]), stamp_ns=0, frame_id="w", typestore=ROS2, dtype="float64")
    assert plain.data.tobytes() == struct.pack("<ddd", 1.0, 2.0, 3.0)
    assert (plain.point_step, plain.row_step, plain.is_dense) == (24, 24, True)


@pytest.mark.parametrize("extra_fields", [False, True])
def test_organised_round_trip_with_padding_and_nan_rows(extra_fields) -> None:
    rng = np.random.default_rng(4)
    grid = rng.uniform(-0.02, 0.02, (4, 5, 3))
    grid[1] = np.nan  # a row the sensor did not see
    grid[3, 2] = [np.nan, 0.0, 0.0]
    msg = encode_xyz(
        grid.reshape(-1, 3),
        stamp_ns=5,
        frame_id="workpiece",
        typestore=ROS2,
        dtype="float64",
        extra_fields=extra_fields,
        organized=(4, 5),
        row_padding=7,
    )
    assert (msg.height, msg.width, msg.is_dense) == (4, 5, False)
    assert msg.row_step == 5 * msg.point_step + 7
    keep = np.isfinite(grid.reshape(-1, 3)).all(axis=1)
    np.testing.assert_array_equal(decode_xyz(msg), grid.reshape(-1, 3)[keep])
    assert len(decode_xyz(msg)) == 14


def test_empty_cloud() -> None:
    msg = encode_xyz(np.empty((0, 3)), stamp_ns=0, frame_id="w", typestore=ROS2)
    assert decode_xyz(msg).shape == (0, 3)


def _xyz_msg():
    return encode_xyz(np.zeros((100, 1, 3)).reshape(-1, 3), stamp_ns=0, frame_id="w", typestore=ROS2)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda m: {"fields": m.fields[:2]}, "no 'z' field"),
        (
            lambda m: {"fields": [*m.fields[:2], dataclasses.replace(m.fields[2], datatype=9)]},
            "unsupported datatype 9 for field 'z'",
        ),
        (
            lambda m: {"fields": [dataclasses.replace(m.fields[0], offset=10), *m.fields[1:]]},
            "field 'x' at offset 10 (4 bytes) does not fit a point of 12 bytes",
        ),
        (lambda m: {"row_step": 1199}, "row_step 1199 is less than width 100 x point_step 12"),
        (
            lambda m: {"data": m.data[:900]},
            "data holds 900 bytes, expected 1200 for 100 x 1 points of 12 bytes",
        ),
        (
            lambda m: {"point_step": 16, "row_step": 1600},
            "data holds 1200 bytes, expected 1600 for 100 x 1 points of 16 bytes",
        ),
    ],
    ids=["no-z", "datatype", "offset", "row-step", "short-data", "point-step"],
)
def test_decode_errors(change, reason) -> None:
    msg = _xyz_msg()
    with pytest.raises(ValueError) as err:
        decode_xyz(dataclasses.replace(msg, **change(msg)))
    assert str(err.value) == reason


def test_encode_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="does not hold 6 points"):
        encode_xyz(np.zeros((6, 3)), stamp_ns=0, frame_id="w", typestore=ROS2, organized=(2, 2))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        encode_xyz(np.zeros((6, 2)), stamp_ns=0, frame_id="w", typestore=ROS2)
