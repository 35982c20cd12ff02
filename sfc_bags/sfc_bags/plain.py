"""Convert decoded messages of any origin (rclpy, rosbags, mcap_ros2) to plain Python values,
so that messages read by different tools can be compared field by field."""
from __future__ import annotations

import array
import dataclasses


def to_plain(obj):
    """rclpy message / rosbags dataclass / mcap_ros2 namespace -> dict, arrays -> lists."""
    if hasattr(obj, "get_fields_and_field_types"):                    # rclpy
        out = {}
        for k, ftype in obj.get_fields_and_field_types().items():
            v = getattr(obj, k)
            if "octet" in ftype:  # rclpy holds byte fields as 1-byte bytes objects
                v = v[0] if ftype == "octet" else [x[0] if isinstance(x, bytes) else x for x in v]
            out[k] = to_plain(v)
        return out
    if hasattr(obj, "__dataclass_fields__"):                          # rosbags
        # rosbags also lists the constants; ROS 2 field names are lower case, constants upper case
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not f.name.startswith("__") and not f.name.isupper()}
    if hasattr(obj, "__slots__") and hasattr(obj, "_type"):           # mcap_ros2
        return {k: to_plain(getattr(obj, k)) for k in obj.__slots__}
    if isinstance(obj, (list, tuple, array.array)):
        return [to_plain(x) for x in obj]
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):              # numpy array / scalar
        return to_plain(obj.tolist())
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    return obj


def diff(a, b, path: str = "") -> list[str]:
    """Field paths where two plain values differ (empty list = equal)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{path}.{k}: missing on one side")
            else:
                out += diff(a[k], b[k], f"{path}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} != {len(b)}"]
        out = []
        for i, (x, y) in enumerate(zip(a, b)):
            out += diff(x, y, f"{path}[{i}]")
        return out
    same = a == b and isinstance(a, bool) == isinstance(b, bool)
    return [] if same else [f"{path}: {a!r} != {b!r}"]
