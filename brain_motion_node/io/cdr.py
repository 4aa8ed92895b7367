"""CDR (XCDR1, little endian) codecs for the fixed-layout messages of the bag contract.

The node and the offline evaluation decode ``/head/imu`` and encode ``/brain/state`` and
``/brain/injury_risk`` with these functions, so both see the same bytes and the same
numbers. They are a few struct calls per message, several times faster than building
rclpy message objects (rclpy deserialize costs about 39 us per Imu here,
docs/ros2_wheels.md). Their output is checked byte for byte against rclpy's
``serialize_message`` in tests/test_cdr.py.

Layout rules used (OMG XCDR1 as produced by Fast DDS / rosidl): 4-byte encapsulation
header ``00 01 00 00`` (CDR_LE), then fields with natural alignment relative to the end
of the encapsulation header; strings are uint32 length (including the NUL) + bytes + NUL.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

CDR_LE_HEADER = b"\x00\x01\x00\x00"

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_IMU_BODY = struct.Struct("<37d")
_VEC3 = struct.Struct("<3d")


class CdrError(ValueError):
    """A message's bytes do not have the layout of its declared type."""


def _align(offset: int, n: int) -> int:
    return (offset + n - 1) // n * n


@dataclass(slots=True)
class ImuSample:
    """One decoded ``sensor_msgs/msg/Imu`` (SI units, sensor frame ``frame_id``).

    ``angular_velocity`` in rad/s, ``linear_acceleration`` (specific force) in m/s^2;
    the covariances are the row-major 3x3 matrices of the message (a first element of -1
    means "unknown" by ROS convention).
    """

    stamp_ns: int
    frame_id: str
    angular_velocity: tuple
    angular_velocity_covariance: tuple
    linear_acceleration: tuple
    linear_acceleration_covariance: tuple


def _read_header(data, off: int = 4) -> tuple[int, str, int]:
    """``std_msgs/Header`` at byte ``off`` (4-aligned): ``(stamp_ns, frame_id, end)``,
    ``end`` the offset after the frame_id's NUL. Raises CdrError / struct.error."""
    sec, nsec = _STAMP.unpack_from(data, off)
    (n,) = _U32.unpack_from(data, off + 8)
    end = off + 12 + n
    if n < 1 or end > len(data):
        raise CdrError("bad frame_id length %d" % n)
    return sec * 1_000_000_000 + nsec, bytes(data[off + 12: end - 1]).decode("utf-8", "replace"), end


def decode_imu(data: bytes | memoryview) -> ImuSample:
    """Decode the CDR bytes of a ``sensor_msgs/msg/Imu``; raises CdrError."""
    try:
        if bytes(data[0:2]) != b"\x00\x01":
            raise CdrError("not little-endian CDR (encapsulation %r)" % bytes(data[0:4]))
        stamp_ns, frame_id, end = _read_header(data)
        v = _IMU_BODY.unpack_from(data, 4 + _align(end - 4, 8))
    except struct.error as exc:
        raise CdrError("truncated Imu message (%s)" % exc) from None
    return ImuSample(
        stamp_ns=stamp_ns,
        frame_id=frame_id,
        angular_velocity=v[13:16],
        angular_velocity_covariance=v[16:25],
        linear_acceleration=v[25:28],
        linear_acceleration_covariance=v[28:37],
    )


_IMU_LAYOUTS: dict = {}  # frame_id length (with NUL) -> Struct of the message from byte 4
#: frame_id bytes -> str (also the compiled burst decoder's: kernels.imu_burst_columns)
FRAME_IDS: dict = {}


def decode_imu_fields(data: bytes | memoryview) -> tuple:
    """:func:`decode_imu` for the live node's hot path: the same values as a tuple
    ``(stamp_ns, frame_id, angular_velocity, linear_acceleration,
    angular_velocity_covariance, linear_acceleration_covariance)``, with one ``struct``
    call per message (one layout per frame_id length, cached). Raises CdrError."""
    try:
        if data[0] != 0 or data[1] != 1:
            raise CdrError("not little-endian CDR (encapsulation %r)" % bytes(data[0:4]))
        (n,) = _U32.unpack_from(data, 12)
        layout = _IMU_LAYOUTS.get(n)
        if layout is None:
            if n < 1 or 16 + n > len(data):
                raise CdrError("bad frame_id length %d" % n)
            pad = _align(12 + n, 8) - (12 + n)
            layout = struct.Struct(f"<iII{n}s{pad}x37d")
            if len(_IMU_LAYOUTS) < 64:  # a stream has one frame_id; garbage does not grow it
                _IMU_LAYOUTS[n] = layout
        v = layout.unpack_from(data, 4)
    except (struct.error, IndexError) as exc:
        raise CdrError("truncated Imu message (%s)" % exc) from None
    fb = v[3]
    frame_id = FRAME_IDS.get(fb)
    if frame_id is None:
        frame_id = fb[:-1].decode("utf-8", "replace")
        if len(FRAME_IDS) < 64:
            FRAME_IDS[fb] = frame_id
    return (v[0] * 1_000_000_000 + v[1], frame_id, v[17:20], v[29:32], v[20:29], v[32:41])


def decode_imu_rows(rows):
    """Decode many ``sensor_msgs/msg/Imu`` of one layout at once (numpy).

    ``rows``: 2-D uint8 array, one message's CDR bytes per row (all the same length).
    Returns the columns ``(stamp_ns, frame_id, angular_velocity, linear_acceleration,
    angular_velocity_covariance, linear_acceleration_covariance)`` as lists with one entry
    per row, holding exactly the values :func:`decode_imu` gives (ints, str, floats), or
    None when the rows do not share one valid layout (encapsulation, ``frame_id``): decode
    them one by one with :func:`decode_imu` then.
    """
    import numpy as np

    k, length = rows.shape
    if k == 0 or length < 16:
        return None
    if not (bool(np.all(rows[:, 0] == 0)) and bool(np.all(rows[:, 1] == 1))):
        return None
    n = int.from_bytes(rows[0, 12:16].tobytes(), "little")
    if n < 1 or 16 + n > length:
        return None
    off = 4 + _align(12 + n, 8)
    if off + _IMU_BODY.size > length:
        return None
    head = rows[:, 12:16 + n]
    if not bool(np.all(head == head[0])):
        return None  # frame_id (or its length) differs between rows
    frame_id = rows[0, 16:16 + n - 1].tobytes().decode("utf-8", "replace")
    stamp = np.ascontiguousarray(rows[:, 4:12]).view("<i4")
    stamp_ns = (stamp[:, 0].astype(np.int64) * 1_000_000_000
                + stamp[:, 1].view("<u4").astype(np.int64)).tolist()
    body = np.ascontiguousarray(rows[:, off:off + _IMU_BODY.size]).view("<f8")
    return (stamp_ns, [frame_id] * k, body[:, 13:16].tolist(), body[:, 25:28].tolist(),
            _same_rows(body[:, 16:25]), _same_rows(body[:, 28:37]))


def _same_rows(a) -> list:
    """``a.tolist()``, sharing one tuple when every row is the same (a sensor's fixed
    covariance): the same float values, without a new object per row."""
    import numpy as np

    first = a[0]
    # compare the bytes, not the floats: NaN rows and -0.0 must stay as they are
    b = np.ascontiguousarray(a).view(np.uint64)
    if bool(np.all(b == b[0])):
        return [tuple(first.tolist())] * len(a)
    return a.tolist()


def _header(stamp_ns: int, frame_id: str) -> bytearray:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    fid = frame_id.encode("utf-8") + b"\x00"
    buf = bytearray(CDR_LE_HEADER)
    buf += _STAMP.pack(sec, nsec)
    buf += _U32.pack(len(fid))
    buf += fid
    return buf


def _pad_to(buf: bytearray, n: int) -> None:
    # alignment is relative to the end of the 4-byte encapsulation header
    body = len(buf) - 4
    buf += b"\x00" * (_align(body, n) - body)


def _string(buf: bytearray, s: str) -> None:
    _pad_to(buf, 4)
    b = s.encode("utf-8") + b"\x00"
    buf += _U32.pack(len(b))
    buf += b


def encode_imu(
    stamp_ns: int,
    frame_id: str,
    angular_velocity,
    linear_acceleration,
    angular_velocity_covariance=(0.0,) * 9,
    linear_acceleration_covariance=(0.0,) * 9,
) -> bytes:
    """Encode a ``sensor_msgs/msg/Imu``; orientation unknown (covariance[0] = -1)."""
    buf = _header(stamp_ns, frame_id)
    _pad_to(buf, 8)
    orientation = (0.0, 0.0, 0.0, 1.0)
    ocov = (-1.0,) + (0.0,) * 8
    buf += _IMU_BODY.pack(
        *orientation, *ocov,
        *map(float, angular_velocity), *map(float, angular_velocity_covariance),
        *map(float, linear_acceleration), *map(float, linear_acceleration_covariance),
    )
    return bytes(buf)


def encode_vector3_stamped(stamp_ns: int, frame_id: str, vector) -> bytes:
    """Encode a ``geometry_msgs/msg/Vector3Stamped``."""
    buf = _header(stamp_ns, frame_id)
    _pad_to(buf, 8)
    buf += _VEC3.pack(*map(float, vector))
    return bytes(buf)


def decode_vector3_stamped(data: bytes | memoryview) -> tuple[int, str, tuple]:
    """Decode a ``geometry_msgs/msg/Vector3Stamped`` -> (stamp_ns, frame_id, (x, y, z))."""
    try:
        stamp_ns, frame_id, end = _read_header(data)
        v = _VEC3.unpack_from(data, 4 + _align(end - 4, 8))
    except struct.error as exc:
        raise CdrError("truncated Vector3Stamped message (%s)" % exc) from None
    return stamp_ns, frame_id, v


_BRAIN_STATE_BODY = struct.Struct("<7dI")
_BRAIN_STATE_PLANES = struct.Struct("<6d")


def write_brain_state(buf: bytearray, stamp_ns: int, frame_id: str, theta: float,
                      theta_rate: float, theta_variance: float, skull_angular_velocity: float,
                      skull_angular_acceleration: float, skull_specific_force_x: float,
                      skull_specific_force_z: float, impact_id: int, model: str,
                      theta_coronal: float = 0.0, theta_axial: float = 0.0,
                      theta_rate_coronal: float = 0.0, theta_rate_axial: float = 0.0,
                      theta_variance_coronal: float = 0.0,
                      theta_variance_axial: float = 0.0) -> None:
    """Append one ``BrainState`` to a CDR stream ``buf`` (which starts with the 4-byte
    encapsulation header; alignment is relative to its end), field order of
    BrainState.msg. The single-message encoder and a message holding a sequence of
    BrainState (a batch) both use it."""
    _pad_to(buf, 4)
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    fid = frame_id.encode("utf-8") + b"\x00"
    buf += _STAMP.pack(sec, nsec)
    buf += _U32.pack(len(fid))
    buf += fid
    _pad_to(buf, 8)
    buf += _BRAIN_STATE_BODY.pack(
        theta, theta_rate, theta_variance, skull_angular_velocity,
        skull_angular_acceleration, skull_specific_force_x, skull_specific_force_z,
        impact_id,
    )
    _string(buf, model)
    _pad_to(buf, 8)
    buf += _BRAIN_STATE_PLANES.pack(theta_coronal, theta_axial, theta_rate_coronal,
                                    theta_rate_axial, theta_variance_coronal,
                                    theta_variance_axial)


def encode_brain_state(stamp_ns: int, frame_id: str, *fields, **planes) -> bytes:
    """Encode a ``brain_motion_msgs/msg/BrainState`` (field order of BrainState.msg):
    ``encode_brain_state(stamp_ns, frame_id, theta, theta_rate, theta_variance,
    skull_angular_velocity, skull_angular_acceleration, skull_specific_force_x,
    skull_specific_force_z, impact_id, model, theta_coronal=0, theta_axial=0,
    theta_rate_coronal=0, theta_rate_axial=0, theta_variance_coronal=0,
    theta_variance_axial=0)`` (see :func:`write_brain_state`)."""
    buf = bytearray(CDR_LE_HEADER)
    write_brain_state(buf, stamp_ns, frame_id, *fields, **planes)
    return bytes(buf)


def _brain_state_layout(nf: int, nm: int, phase: int) -> tuple:
    """One BrainState element as a single Struct, with the paddings of
    :func:`write_brain_state`: frame_id of ``nf`` bytes and model of ``nm`` bytes (NULs
    included), appended where the distance from the CDR origin is ``phase`` modulo 8.
    Fields: sec, nanosec, len(frame_id), frame_id, the 7 doubles and impact_id of the
    body, len(model), model, the 6 per-plane doubles. Returns (Struct, phase after it)."""
    rel = phase
    pad0 = _align(rel, 4) - rel
    rel += pad0 + 12 + nf
    pad1 = _align(rel, 8) - rel
    rel += pad1 + _BRAIN_STATE_BODY.size
    pad2 = _align(rel, 4) - rel
    rel += pad2 + 4 + nm
    pad3 = _align(rel, 8) - rel
    rel += pad3 + _BRAIN_STATE_PLANES.size
    body = _BRAIN_STATE_BODY.format.lstrip("<=!>@")
    planes = _BRAIN_STATE_PLANES.format.lstrip("<=!>@")
    st = struct.Struct(f"<{pad0}xiII{nf}s{pad1}x{body}{pad2}xI{nm}s{pad3}x{planes}")
    return st, rel % 8


_BATCH_LAYOUTS: dict = {}


def brain_state_packer(frame_id: str, model: str):
    """``put(buf, state)``: append one BrainState of a ``pipeline.StateRecord`` (all 15
    fields) to ``buf`` with one struct call, the bytes of :func:`write_brain_state` at the
    same place (tests/test_cdr.py checks every start phase). For the node's hot path."""
    fid = frame_id.encode("utf-8") + b"\x00"
    mod = model.encode("utf-8") + b"\x00"
    nf, nm = len(fid), len(mod)
    layouts = _BATCH_LAYOUTS.get((nf, nm))
    if layouts is None:
        layouts = _BATCH_LAYOUTS[(nf, nm)] = {}

    def put(buf: bytearray, st) -> None:
        phase = (len(buf) - 4) % 8
        lay = layouts.get(phase)
        if lay is None:
            sx, nxt = _brain_state_layout(nf, nm, phase)
            lay = layouts[phase] = (sx.pack, nxt)
        sec, nsec = divmod(st[0], 1_000_000_000)
        buf += lay[0](sec, nsec, nf, fid, *st[1:9], nm, mod, *st[9:15])

    return put


def encode_brain_state_batch(stamp_ns: int, frame_id: str, states, model: str) -> bytes:
    """Encode a ``brain_motion_msgs/msg/BrainStateBatch``: header (``stamp_ns``,
    ``frame_id``) and one BrainState per element of ``states``, each a
    ``pipeline.StateRecord`` (``(stamp_ns, theta ... impact_id, theta_coronal ...
    theta_variance_axial)``); every element has ``frame_id`` and ``model``, as the
    per-sample message would (the bytes of :func:`write_brain_state`, one struct call per
    element)."""
    fid = frame_id.encode("utf-8") + b"\x00"
    mod = model.encode("utf-8") + b"\x00"
    buf = _header(stamp_ns, frame_id)
    _pad_to(buf, 4)
    buf += _U32.pack(len(states))
    nf, nm = len(fid), len(mod)
    layouts = _BATCH_LAYOUTS.get((nf, nm))
    if layouts is None:
        layouts = _BATCH_LAYOUTS[(nf, nm)] = {}
    phase = (len(buf) - 4) % 8
    parts = []
    for st in states:
        lay = layouts.get(phase)
        if lay is None:
            sx, nxt = _brain_state_layout(nf, nm, phase)
            lay = layouts[phase] = (sx.pack, nxt)
        sec, nsec = divmod(st[0], 1_000_000_000)
        parts.append(lay[0](sec, nsec, nf, fid, *st[1:9], nm, mod, *st[9:15]))
        phase = lay[1]
    buf += b"".join(parts)
    return bytes(buf)


def encode_brain_states(stamp_ns, values, impact_id, frame_id: str, model: str, planes=None):
    """Encode many ``BrainState`` at once (numpy): row i has exactly the bytes of
    ``encode_brain_state(stamp_ns[i], frame_id, *values[i], impact_id[i], model, *planes[i])``.

    stamp_ns: int64 array (N,); values: float64 array (N, 7) in the field order of
    BrainState.msg (theta ... skull_specific_force_z); impact_id: integer array (N,);
    planes: float64 array (N, 6) (theta_coronal ... theta_variance_axial) or None (zeros).
    Returns a uint8 array (N, message length). Raises CdrError (as ``struct`` would make
    the single-message encoder fail) for a stamp or an impact id out of its field's range.
    """
    import numpy as np

    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    impact_id = np.asarray(impact_id, dtype=np.int64)
    k = len(stamp_ns)
    template = np.frombuffer(encode_brain_state(0, frame_id, *(0.0,) * 7, 0, model), np.uint8)
    length = len(template)
    fid = len(frame_id.encode("utf-8")) + 1
    off = 4 + _align(12 + fid, 8)
    mlen = len(model.encode("utf-8")) + 1
    poff = 4 + _align(_align(off + 60 - 4, 4) + 4 + mlen, 8)
    sec, nsec = np.divmod(stamp_ns, 1_000_000_000)  # floor division, as divmod()
    if k and (sec.min() < -2**31 or sec.max() >= 2**31 or impact_id.min() < 0
              or impact_id.max() >= 2**32):
        raise CdrError("BrainState stamp or impact_id out of range")
    dt = np.dtype({"names": ["sec", "nsec", "v", "impact", "planes"],
                   "formats": ["<i4", "<u4", ("<f8", (7,)), "<u4", ("<f8", (6,))],
                   "offsets": [4, 8, off, off + 56, poff], "itemsize": length})
    out = np.empty((k, length), np.uint8)
    out[:] = template
    rec = out.reshape(-1).view(dt)
    rec["sec"] = sec
    rec["nsec"] = nsec
    rec["v"] = values
    rec["impact"] = impact_id
    if planes is not None:
        rec["planes"] = np.asarray(planes, dtype=np.float64)
    return out


BRAIN_STATE_FIELDS = (
    "theta", "theta_rate", "theta_variance", "skull_angular_velocity",
    "skull_angular_acceleration", "skull_specific_force_x", "skull_specific_force_z",
    "impact_id",
)
BRAIN_STATE_PLANE_FIELDS = (
    "theta_coronal", "theta_axial", "theta_rate_coronal", "theta_rate_axial",
    "theta_variance_coronal", "theta_variance_axial",
)


def read_brain_state(data, off: int = 4) -> tuple[dict, int]:
    """Decode one ``BrainState`` starting at byte ``off`` of a CDR stream (alignment
    relative to byte 4, the end of the encapsulation header). Returns ``(fields, end)``,
    ``end`` the offset after it (for a sequence of them). Raises CdrError."""
    try:
        stamp_ns, frame_id, end = _read_header(data, 4 + _align(off - 4, 4))
        off = 4 + _align(end - 4, 8)
        vals = _BRAIN_STATE_BODY.unpack_from(data, off)
        off += _BRAIN_STATE_BODY.size
        off = 4 + _align(off - 4, 4)
        (m,) = _U32.unpack_from(data, off)
        if m < 1 or off + 4 + m > len(data):
            raise CdrError("bad model length %d" % m)
        model = bytes(data[off + 4: off + 4 + m - 1]).decode("utf-8", "replace")
        off = 4 + _align(off + 4 + m - 4, 8)
        planes = _BRAIN_STATE_PLANES.unpack_from(data, off)
        off += _BRAIN_STATE_PLANES.size
    except struct.error as exc:
        raise CdrError("truncated BrainState message (%s)" % exc) from None
    out = dict(zip(BRAIN_STATE_FIELDS, vals))
    out.update(zip(BRAIN_STATE_PLANE_FIELDS, planes))
    out["stamp_ns"] = stamp_ns
    out["frame_id"] = frame_id
    out["model"] = model
    return out, off


def decode_brain_state(data: bytes | memoryview) -> dict:
    """Decode a ``brain_motion_msgs/msg/BrainState`` into a dict of its fields."""
    return read_brain_state(data, 4)[0]


def decode_brain_state_batch(data: bytes | memoryview) -> tuple[int, str, list[dict]]:
    """Decode a ``brain_motion_msgs/msg/BrainStateBatch`` -> (stamp_ns, frame_id, states),
    each state a dict as :func:`decode_brain_state` gives (read with
    :func:`read_brain_state` at its offset in the sequence)."""
    try:
        stamp_ns, frame_id, end = _read_header(data)
        off = 4 + _align(end - 4, 4)
        (k,) = _U32.unpack_from(data, off)
        off += 4
        if k > len(data):  # each element takes far more than a byte
            raise CdrError("bad sequence length %d" % k)
    except struct.error as exc:
        raise CdrError("truncated BrainStateBatch message (%s)" % exc) from None
    states = []
    for _ in range(k):
        try:
            st, off = read_brain_state(data, off)
        except CdrError as exc:
            raise CdrError("truncated BrainStateBatch message (%s)" % exc) from None
        states.append(st)
    return stamp_ns, frame_id, states


_RISK_DOUBLES = struct.Struct("<8d")
_RISK_TAIL = struct.Struct("<I??")
_RISK_PLANES = struct.Struct("<3d")

INJURY_RISK_FIELDS = (
    "at_risk", "risk", "peak_theta", "bric", "damage", "hic15", "peak_angular_velocity",
    "peak_angular_acceleration", "peak_linear_acceleration", "impact_id",
    "impact_complete", "impact_incomplete",
    "peak_theta_coronal", "peak_theta_axial", "peak_theta_combined", "dominant_plane",
)


def encode_injury_risk(
    stamp_ns: int,
    frame_id: str,
    at_risk: bool,
    risk: float,
    peak_theta: float,
    bric: float,
    damage: float,
    hic15: float,
    peak_angular_velocity: float,
    peak_angular_acceleration: float,
    peak_linear_acceleration: float,
    impact_id: int,
    impact_complete: bool,
    impact_incomplete: bool,
    peak_theta_coronal: float = 0.0,
    peak_theta_axial: float = 0.0,
    peak_theta_combined: float = 0.0,
    dominant_plane: str = "",
) -> bytes:
    """Encode a ``brain_motion_msgs/msg/InjuryRisk`` (field order of InjuryRisk.msg)."""
    buf = _header(stamp_ns, frame_id)
    buf += b"\x01" if at_risk else b"\x00"
    _pad_to(buf, 8)
    buf += _RISK_DOUBLES.pack(
        risk, peak_theta, bric, damage, hic15, peak_angular_velocity,
        peak_angular_acceleration, peak_linear_acceleration,
    )
    buf += _RISK_TAIL.pack(impact_id, bool(impact_complete), bool(impact_incomplete))
    _pad_to(buf, 8)
    buf += _RISK_PLANES.pack(peak_theta_coronal, peak_theta_axial, peak_theta_combined)
    _string(buf, dominant_plane)
    return bytes(buf)


def decode_injury_risk(data: bytes | memoryview) -> dict:
    """Decode a ``brain_motion_msgs/msg/InjuryRisk`` into a dict of its fields."""
    try:
        stamp_ns, frame_id, off = _read_header(data)
        at_risk = bool(data[off])
        off = 4 + _align(off + 1 - 4, 8)
        d = _RISK_DOUBLES.unpack_from(data, off)
        off += _RISK_DOUBLES.size
        tail = _RISK_TAIL.unpack_from(data, off)
        off = 4 + _align(off + _RISK_TAIL.size - 4, 8)
        planes = _RISK_PLANES.unpack_from(data, off)
        off += _RISK_PLANES.size
        (m,) = _U32.unpack_from(data, off)
        if m < 1 or off + 4 + m > len(data):
            raise CdrError("bad dominant_plane length %d" % m)
        plane = bytes(data[off + 4: off + 4 + m - 1]).decode("utf-8", "replace")
    except (struct.error, IndexError) as exc:
        raise CdrError("truncated InjuryRisk message (%s)" % exc) from None
    out = dict(zip(INJURY_RISK_FIELDS, (at_risk, *d, *tail, *planes, plane)))
    out["stamp_ns"] = stamp_ns
    out["frame_id"] = frame_id
    return out


def finite_or(x: float, default: float = 0.0) -> float:
    """Guard for outputs: a non-finite value is never published."""
    return x if math.isfinite(x) else default
