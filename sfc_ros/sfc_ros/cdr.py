"""The one reader of serialized (CDR) ROS 2 messages: its layouts come from the message definitions.

A node that takes samples raw (the plant's /sfc/setpoint, every input :class:`sfc_ros.input_auth.NodeAuth`
verifies, the rogue publisher's templates) reads their fields straight from the CDR bytes instead of
building rclpy's message object (22-140 µs a sample here; a flood of forged samples is refused from
the bytes). Nothing of ``sfc_interfaces/msg`` is written here: :func:`layout` reads a message type's
definition through rosidl's type introspection (the generated class' ``get_fields_and_field_types()``
and ``SLOT_TYPES``, rosidl_parser definitions, nested types followed), once per type, and compiles it
into a plan of ``struct`` reads:

* every run of fixed-size fields between two variable-length ones (e.g. ``uint32 step, float64 q_pm,
  q_air, q_tm``; ``uint64 signer_sequence, uint8[32] signer_tag``) is one ``struct.Struct`` with its
  padding in the format, one per alignment the run can start at (CDR aligns each value to its size
  relative to the data after the 4-byte encapsulation header, so a run after a string starts at any
  of 8 residues);
* a string is its length checked against its bound (before anything else is read of it: a 100 kB
  string costs one comparison), then a slice: strings stay bytes, the caller decodes what it uses;
* a sequence of numbers is its count checked against its bound, then one slice in the sample's byte
  order (:func:`numbers` turns it into values); arrays of numbers (``uint8[32]``) are slices in their run;
* a sequence of strings is read per string, except when its bytes are those of the last sample's at
  the same place (one comparison; every NARX state of a run carries the same names).

Plain CDR (XCDR1) as Fast DDS writes ROS 2 messages, little- or big-endian; a sample in another
encoding (XCDR2, parameter lists) gives None from :meth:`Layout.read` (deserialize it the ordinary
way); a sample that does not fit the layout (truncated, a length over its bound) raises
:class:`Unreadable` naming the field. Types the loop does not use (wstrings, ``long double``,
sequences or arrays of messages, arrays of strings) are refused when the layout is built (TypeError).
tests/test_ros_cdr.py checks every field of every sfc_interfaces message against rclpy's
serialization, at every alignment and string-length edge and at every truncation.
"""
from __future__ import annotations

import array
import importlib
import struct
import sys
from typing import Dict, List, Mapping, Optional, Tuple

from rosidl_parser import definition as idl

#: CDR alignment is relative to the data after the 4-byte encapsulation header
BASE = 4
#: the bounds of an unbounded string [bytes, with its NUL] and sequence [items] read
MAX_STRING_BYTES = 1 << 20
MAX_ITEMS = 1 << 16
#: encapsulation identifiers of plain CDR (XCDR1) -> struct byte order
ENCAPSULATIONS = {b"\x00\x01": "<", b"\x00\x00": ">"}
HOST_ORDER = "<" if sys.byteorder == "little" else ">"

#: rosidl basic types -> (struct code, size)
_BASIC = {"boolean": ("?", 1), "octet": ("B", 1), "char": ("B", 1), "uint8": ("B", 1), "int8": ("b", 1),
          "uint16": ("H", 2), "int16": ("h", 2), "uint32": ("I", 4), "int32": ("i", 4),
          "uint64": ("Q", 8), "int64": ("q", 8), "float": ("f", 4), "double": ("d", 8)}
#: struct code -> array.array typecode of the same size (for :func:`numbers`)
_ARRAY_CODES = {"?": "B", "B": "B", "b": "b", "H": "H", "h": "h", "I": "I", "i": "i", "Q": "Q", "q": "q",
                "f": "f", "d": "d"}


class Unreadable(Exception):
    """A sample that does not fit its layout. ``field``: the dotted field name; ``length``: what the
    sample claims for it (bytes of a string, items of a sequence) when that is over its bound, -1 when
    the sample ends inside it; ``values``: the fields read before it (in :attr:`Layout.names` order)."""

    def __init__(self, field: str, length: int, values: list):
        super().__init__(f"{field}: " + (f"{length} over its bound" if length >= 0 else "the sample ends inside it"))
        self.field, self.length, self.values = field, length, values


class Field:
    """One flattened field of a layout: dotted ``name``, ``kind`` ('number', 'bytes' for an array of
    numbers, 'string', 'numbers' for a sequence of numbers, 'strings'), its struct ``code`` for numbers."""

    __slots__ = ("name", "kind", "code", "size", "count", "bound")

    def __init__(self, name: str, kind: str, code: str = "", size: int = 0, count: int = 0, bound: int = 0):
        self.name, self.kind, self.code, self.size, self.count, self.bound = name, kind, code, size, count, bound

    def __repr__(self) -> str:
        return f"Field({self.name!r}, {self.kind!r}, {self.code!r})"


def _message_class(t: idl.NamespacedType):
    return getattr(importlib.import_module(".".join(t.namespaces)), t.name)


def _flatten(msg_type, prefix: str, limits: Mapping[str, int], out: List[Field]) -> None:
    fields = msg_type.get_fields_and_field_types()
    slot_types = msg_type.SLOT_TYPES
    if len(fields) != len(slot_types):
        raise TypeError(f"{msg_type.__name__}: {len(fields)} fields but {len(slot_types)} slot types")
    for name, t in zip(fields, slot_types):
        full = prefix + name
        if isinstance(t, idl.NamespacedType):
            _flatten(_message_class(t), full + ".", limits, out)
        elif isinstance(t, idl.BasicType):
            out.append(Field(full, "number", *_basic(t, full)))
        elif isinstance(t, idl.AbstractString) and not isinstance(t, idl.AbstractWString):
            bound = t.maximum_size + 1 if isinstance(t, idl.BoundedString) else MAX_STRING_BYTES
            out.append(Field(full, "string", bound=min(bound, limits.get(full, bound))))
        elif isinstance(t, idl.Array) and isinstance(t.value_type, idl.BasicType):
            code, size = _basic(t.value_type, full)
            out.append(Field(full, "bytes", code, size, count=t.size))
        elif isinstance(t, idl.AbstractSequence):
            bound = t.maximum_size if isinstance(t, idl.BoundedSequence) else MAX_ITEMS
            bound = min(bound, limits.get(full, bound))
            v = t.value_type
            if isinstance(v, idl.BasicType):
                code, size = _basic(v, full)
                out.append(Field(full, "numbers", code, size, bound=bound))
            elif isinstance(v, idl.AbstractString) and not isinstance(v, idl.AbstractWString):
                sb = v.maximum_size + 1 if isinstance(v, idl.BoundedString) else MAX_STRING_BYTES
                out.append(Field(full, "strings", size=min(sb, limits.get(full + "[]", sb)), bound=bound))
            else:
                raise TypeError(f"{full}: a sequence of {type(v).__name__} is not read by sfc_ros.cdr")
        else:
            raise TypeError(f"{full}: {type(t).__name__} is not read by sfc_ros.cdr")


def _basic(t: idl.BasicType, name: str) -> Tuple[str, int]:
    try:
        return _BASIC[t.typename]
    except KeyError:
        raise TypeError(f"{name}: {t.typename} is not read by sfc_ros.cdr") from None


# ------------------------------------------------------------------------------------- the plan
def _run_structs(run: List[Field], e: str):
    """The Structs of a run of fixed-size fields, one per start residue (offset - BASE) mod 8, the
    padding inside each; and per residue the end of each field relative to the start."""
    structs, ends = [], []
    for r in range(8):
        fmt, p, field_ends = e, r, []
        for f in run:
            pad = (-p) % f.size
            n = f.size * (f.count or 1)
            fmt += "x" * pad + (f"{n}s" if f.kind == "bytes" else f.code)
            p += pad + n
            field_ends.append(p - r)
        structs.append(struct.Struct(fmt))
        ends.append(tuple(field_ends))
    return tuple(structs), tuple(ends)


def _short(names, ends, off: int, n: int, out: list):
    """Raise Unreadable for the first field of a run that does not fit before ``n``."""
    raise Unreadable(next(name for name, end in zip(names, ends) if off + end > n), -1, out)


def _strings_reader(f: Field, e: str):
    """A reader of one sequence of strings: ``read(raw, off, n, out) -> off``. A sequence whose bytes
    are those of the last one read here (one comparison) gives the same strings without reading them."""
    u32 = struct.Struct(e + "I").unpack_from
    name, bound, string_bound = f.name, f.bound, f.size
    seen = [(b"", ())]      # (the wire bytes of the last sequence read here, its strings)

    def read(raw, off, n, out):
        start = off = (off + 3) & -4                # 4-alignment relative to BASE (4) is absolute
        span, items = seen[0]
        if span and raw.startswith(span, off):
            out.append(items)
            return off + len(span)
        if off + 4 > n:
            raise Unreadable(name, -1, out)
        (k,) = u32(raw, off)
        off += 4
        if k > bound:
            raise Unreadable(name, k, out)
        got = []
        for _ in range(k):
            off = (off + 3) & -4
            if off + 4 > n:
                raise Unreadable(name, -1, out)
            (m,) = u32(raw, off)
            off += 4
            if m > string_bound:
                raise Unreadable(name, m, out)
            if off + m > n:
                raise Unreadable(name, -1, out)
            got.append(raw[off:off + m - 1] if m else b"")
            off += m
        items = tuple(got)
        seen[0] = (raw[start:off], items)
        out.append(items)
        return off
    return read


def _compile(fields: List[Field], e: str):
    """The reader of ``fields`` in byte order ``e``: the source of one straight-line function
    ``read(raw, n) -> (values, end)`` (a struct read per run of fixed-size fields, a length check and a
    slice per string or sequence) and the function. Where the offset's residue mod 8 is known (from
    the start up to the first variable-length field) a run's Struct is a constant, else it is picked by
    the residue."""
    env: dict = {"Unreadable": Unreadable, "_short": _short, "u32": struct.Struct(e + "I").unpack_from}
    lines = ["def read(raw, n):", "    out = []", f"    off = {BASE}"]
    add = lines.append
    residue: Optional[int] = 0          # (off - BASE) % 8 when known here
    groups: List[list] = []
    for f in fields:
        if f.kind in ("number", "bytes") and groups and isinstance(groups[-1], list):
            groups[-1].append(f)
        else:
            groups.append([f] if f.kind in ("number", "bytes") else f)
    for j, g in enumerate(groups):
        if isinstance(g, list):                          # a run of fixed-size fields
            structs, ends = _run_structs(g, e)
            env[f"N{j}"] = tuple(f.name for f in g)
            if residue is not None:
                env[f"S{j}"], env[f"E{j}"] = structs[residue], ends[residue]
                size = structs[residue].size
                add(f"    if off + {size} > n: _short(N{j}, E{j}, off, n, out)")
                add(f"    out += S{j}.unpack_from(raw, off)")
                add(f"    off += {size}")
                residue = (residue + size) % 8
            else:
                env[f"S{j}"], env[f"E{j}"] = structs, ends
                add(f"    r = (off - {BASE}) & 7")
                add(f"    s = S{j}[r]")
                add(f"    if off + s.size > n: _short(N{j}, E{j}[r], off, n, out)")
                add("    out += s.unpack_from(raw, off)")
                add("    off += s.size")
            continue
        f = g
        env[f"N{j}"] = f.name
        if f.kind == "strings":
            env[f"R{j}"] = _strings_reader(f, e)
            add(f"    off = R{j}(raw, off, n, out)")
            residue = None
            continue
        if residue is None or residue % 4:
            add("    off = (off + 3) & -4")                # 4-alignment relative to BASE (4) is absolute
        add(f"    if off + 4 > n: raise Unreadable(N{j}, -1, out)")
        add("    (k,) = u32(raw, off)")
        add("    off += 4")
        add(f"    if k > {f.bound}: raise Unreadable(N{j}, k, out)")
        if f.kind == "string":
            add(f"    if off + k > n: raise Unreadable(N{j}, -1, out)")
            add("    out.append(raw[off:off + k - 1] if k else b'')")
            add("    off += k")
        else:                                            # a sequence of numbers
            if f.size == 8:
                add(f"    if k: off = ((off + 3) & -8) + {BASE}")     # 8-alignment relative to BASE
            elif f.size == 2:
                add("    if k: off = (off + 1) & -2")
            add(f"    end = off + {f.size} * k")
            add(f"    if end > n: raise Unreadable(N{j}, -1, out)")
            add("    out.append(raw[off:end])")
            add("    off = end")
        residue = None
    add("    return out, off")
    source = "\n".join(lines) + "\n"
    exec(compile(source, f"<sfc_ros.cdr {e}>", "exec"), env)
    return source, env["read"]


class Layout:
    """The compiled plan of one message type (see the module docstring); build it with :func:`layout`.
    :attr:`source` holds the generated readers' code per byte order."""

    def __init__(self, msg_type, limits: Optional[Mapping[str, int]] = None, until: Optional[str] = None):
        fields: List[Field] = []
        _flatten(msg_type, "", dict(limits or {}), fields)
        if until is not None:
            fields = fields[:[f.name for f in fields].index(until) + 1]
        self.msg_type = msg_type
        self.fields: Tuple[Field, ...] = tuple(fields)
        self.names: Tuple[str, ...] = tuple(f.name for f in fields)
        self.index: Dict[str, int] = {name: i for i, name in enumerate(self.names)}
        compiled = {e: _compile(fields, e) for e in ("<", ">")}
        self.source = {e: c[0] for e, c in compiled.items()}
        self._readers = {head: (e, compiled[e][1]) for head, e in ENCAPSULATIONS.items()}

    def read(self, raw) -> Optional[Tuple[str, list, int]]:
        """(byte order '<' / '>', the values of :attr:`names` in order, the offset after the last field) of
        a serialized sample; None when it is not plain CDR; :class:`Unreadable` when it does not fit.
        Numbers as Python values (bool for booleans), strings as UTF-8 bytes without the NUL, sequences
        of strings as tuples of such bytes, arrays and sequences of numbers as their bytes in the
        sample's order (:func:`numbers`)."""
        if raw.__class__ is not bytes:
            raw = bytes(raw)
        got = self._readers.get(raw[:2])
        if got is None:
            return None
        e, reader = got
        out, end = reader(raw, len(raw))
        return e, out, end


_LAYOUTS: Dict[tuple, Layout] = {}


def layout(msg_type, limits: Optional[Mapping[str, int]] = None, until: Optional[str] = None) -> Layout:
    """The :class:`Layout` of ``msg_type`` (built once per type, limits and end). ``limits``: tighter
    bounds by dotted field name (bytes with the NUL for a string, items for a sequence, ``name[]`` for
    the strings of a sequence of strings); ``until``: the last field read (what follows is not read)."""
    key = (msg_type, tuple(sorted((limits or {}).items())), until)
    got = _LAYOUTS.get(key)
    if got is None:
        got = _LAYOUTS[key] = Layout(msg_type, limits, until)
    return got


def numbers(b: bytes, code: str, e: str):
    """The values of an array / sequence of numbers read as bytes (struct ``code``, byte order ``e``)
    as an ``array.array`` (booleans as 0 / 1)."""
    a = array.array(_ARRAY_CODES[code])
    a.frombytes(b)
    if e != HOST_ORDER:
        a.byteswap()
    return a


def big_endian(b: bytes, code: str, e: str) -> bytes:
    """An array / sequence of numbers read as bytes in byte order ``e``, as big-endian bytes."""
    if e == ">" or code in ("?", "B", "b"):
        return b
    a = array.array(_ARRAY_CODES[code])
    a.frombytes(b)
    a.byteswap()
    return a.tobytes()
