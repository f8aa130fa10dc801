"""Fast readers for the two CDR layouts a replay reads 100 000s of times.

``geometry_msgs/msg/PoseStamped`` and ``std_msgs/msg/Float64MultiArray``
(little-endian XCDR1, as ROS 2 writes them). Full deserialization through
rclpy costs ~80 µs a message here; these take a few. Anything else goes
through rclpy. Alignment in CDR is relative to the byte after the 4-byte
encapsulation header.
"""

from __future__ import annotations

import struct

import numpy as np

_U32 = struct.Struct("<I")
_POSE = struct.Struct("<7d")


def _check(data: bytes) -> None:
    if data[1] != 0x01:  # CDR_LE
        raise ValueError("only little-endian CDR is read here")


def _align(offset: int, n: int) -> int:
    rel = offset - 4
    return offset + (-rel % n)


def _skip_string(data: bytes, offset: int) -> int:
    offset = _align(offset, 4)
    (length,) = _U32.unpack_from(data, offset)
    return offset + 4 + length


def read_float64_multiarray(data: bytes) -> np.ndarray:
    """``data`` field of a serialized Float64MultiArray."""
    _check(data)
    offset = 4
    (n_dims,) = _U32.unpack_from(data, offset)
    offset += 4
    for _ in range(n_dims):
        offset = _skip_string(data, offset)
        offset = _align(offset, 4) + 8          # size, stride
    offset = _align(offset, 4) + 4              # data_offset
    offset = _align(offset, 4)
    (count,) = _U32.unpack_from(data, offset)
    offset = _align(offset + 4, 8)
    return np.frombuffer(data, dtype="<f8", count=count, offset=offset)


def read_pose_stamped(data: bytes) -> tuple[float, tuple[float, ...]]:
    """(stamp in seconds, (px, py, pz, qx, qy, qz, qw)) of a serialized PoseStamped."""
    _check(data)
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    offset = _skip_string(data, 12)
    offset = _align(offset, 8)
    return sec + 1e-9 * nanosec, _POSE.unpack_from(data, offset)
