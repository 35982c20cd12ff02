"""Command authority: who may set the plant's flows. Signing and checking of FlowSetpoint, no ROS.

Every setpoint a controller publishes carries ``controller_id``, a per-publisher ``sequence``
number that only increases, and ``auth_tag`` = HMAC-SHA256 under a per-deployment shared key over
the canonical byte string of (step, stamp, the three flows as IEEE doubles, source, sequence,
controller_id) (:func:`canonical_bytes`). The plant applies a setpoint only if the tag verifies
under the key of the controller id it accepts, the sequence is above the last one it accepted
from that id, and (as before) the setpoint answers the step the plant waits for. Because step and
stamp are inside the tag, a recorded setpoint cannot be replayed for another step, and one for the
same step cannot be applied twice.

The key is a file holding at least 32 random bytes as hexadecimal text (64 hex digits or more;
whitespace ignored). :func:`load_key` refuses a key file that others can read or write, a
non-regular file, and a short or malformed key, with a :class:`KeyFileError` naming the file;
:func:`create_key_file` writes a fresh random key (``secrets``) with mode 0600. docs/authority.md
says what this protects against and what it does not.

Strings are bounded before any work (:data:`MAX_SOURCE_CHARS`, :data:`MAX_ID_CHARS`), so that a
flood of huge strings costs a length check each, and the tag check (a few microseconds) comes
before anything else.
"""
from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import struct
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, Optional, Tuple

#: bytes of an authentication tag (HMAC-SHA256)
TAG_BYTES = 32
#: the shortest key accepted [bytes]
MIN_KEY_BYTES = 32
#: bytes of a key made by :func:`create_key_file`
NEW_KEY_BYTES = 32
#: longest ``source`` a setpoint may carry [characters] ("fallback" is the longest the contract uses)
MAX_SOURCE_CHARS = 32
#: longest ``controller_id`` [characters]
MAX_ID_CHARS = 64
#: the largest key file read [bytes] (a key file is a line of hex; anything larger is not one)
MAX_KEY_FILE_BYTES = 4096
#: domain separation: a tag over these bytes is a FlowSetpoint command of this protocol version
CONTEXT = b"sfc/FlowSetpoint/command/v1\x00"

_FIXED = struct.Struct(">IqdddQ")       # step, stamp [ns], q_pm, q_air, q_tm, sequence


class KeyFileError(ValueError):
    """A key file that cannot be used; the message names the file and the problem."""


# ------------------------------------------------------------------------------------ key files
def read_owner_only(path: str, what: str, missing_hint: str, limit: int, too_large: str,
                    warn: Optional[Callable[[str], None]] = None) -> bytes:
    """The bytes of ``path``, a file that only its owner may read or write (a key file, a key ring).
    Raises :class:`KeyFileError`, ``what`` and the path first, when no path is given, the file is
    missing (``missing_hint`` added), not a regular file, open to group or others (mode & 0o077),
    over ``limit`` bytes ("too large for ``too_large``") or unreadable; ``warn(text)``, if given, is
    called for a file owned by another user than this process's."""
    if not path:
        raise KeyFileError(f"{what}: no path given")
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise KeyFileError(f"{what} {path}: does not exist ({missing_hint})") from None
    except OSError as exc:
        raise KeyFileError(f"{what} {path}: cannot stat it ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"{what} {path}: not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise KeyFileError(f"{what} {path}: mode {mode:04o} lets others than its owner read or write it; "
                           f"chmod 600 {path}")
    if hasattr(os, "geteuid") and st.st_uid != os.geteuid() and warn is not None:
        warn(f"{what} {path} is owned by uid {st.st_uid}, not by this process (uid {os.geteuid()})")
    if st.st_size > limit:
        raise KeyFileError(f"{what} {path}: {st.st_size} bytes, too large for {too_large}")
    try:
        with open(path, "rb") as fh:
            return fh.read(limit + 1)
    except OSError as exc:
        raise KeyFileError(f"{what} {path}: cannot read it ({exc.strerror})") from None


def load_key(path: str, warn: Optional[Callable[[str], None]] = None) -> bytes:
    """The key in ``path`` (hex text, >= :data:`MIN_KEY_BYTES` bytes). Raises :class:`KeyFileError`
    when the file is missing, not a regular file, readable or writable by others than its owner
    (mode & 0o077; group access is refused too: a key shared by a group is a key the group's every
    process holds), too large, not hex or too short. ``warn(text)`` is called for a key file owned
    by another user than this process's."""
    path = os.fspath(path)
    raw = read_owner_only(path, "authority key file", "create one: docs/authority.md", MAX_KEY_FILE_BYTES,
                          f"a key file (a line of hex digits, at most {MAX_KEY_FILE_BYTES} bytes)", warn)
    text = b"".join(raw.split())
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        raise KeyFileError(f"authority key file {path}: not hexadecimal text (expected at least "
                           f"{2 * MIN_KEY_BYTES} hex digits, e.g. from `openssl rand -hex 32`)") from None
    if len(key) < MIN_KEY_BYTES:
        raise KeyFileError(f"authority key file {path}: key of {len(key)} bytes, at least {MIN_KEY_BYTES} "
                           "needed")
    return key


def new_key(n_bytes: int = NEW_KEY_BYTES) -> bytes:
    """A fresh random key (``secrets``)."""
    if n_bytes < MIN_KEY_BYTES:
        raise ValueError(f"a key needs at least {MIN_KEY_BYTES} bytes, not {n_bytes}")
    return secrets.token_bytes(n_bytes)


def create_key_file(path: str, n_bytes: int = NEW_KEY_BYTES) -> str:
    """Write a fresh random key (``secrets.token_hex``) to a new file ``path`` with mode 0600;
    FileExistsError if it exists (a key is never overwritten). Returns the path."""
    if n_bytes < MIN_KEY_BYTES:
        raise ValueError(f"a key needs at least {MIN_KEY_BYTES} bytes, not {n_bytes}")
    path = os.fspath(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.fchmod(fd, 0o600)              # whatever the umask
        os.write(fd, (secrets.token_hex(n_bytes) + "\n").encode("ascii"))
    finally:
        os.close(fd)
    return path


def fresh_key_file(path: str) -> str:
    """A new random key at ``path`` (mode 0600), replacing a key file left there (a run's key:
    ``sfc run`` makes one per run in the run's log directory). Returns the path."""
    path = os.fspath(path)
    if os.path.lexists(path):
        os.remove(path)
    return create_key_file(path)


# ------------------------------------------------------------------------------------ tags
def stamp_ns(sec: int, nanosec: int) -> int:
    """A builtin_interfaces/Time as integer nanoseconds (exact)."""
    return int(sec) * 1_000_000_000 + int(nanosec)


def canonical_bytes(step: int, stamp_ns: int, q_pm_m3s: float, q_air_m3s: float, q_tm_m3s: float,
                    source: str, sequence: int, controller_id: str) -> bytes:
    """The bytes a tag covers: the context, step (uint32), stamp (int64 ns), the flows as big-endian
    IEEE doubles, sequence (uint64), then source and controller_id as length-prefixed UTF-8.
    ValueError/struct.error for values outside their wire types."""
    src = source.encode("utf-8")
    cid = controller_id.encode("utf-8")
    return b"".join((CONTEXT, _FIXED.pack(int(step), int(stamp_ns), float(q_pm_m3s), float(q_air_m3s),
                                          float(q_tm_m3s), int(sequence)),
                     struct.pack(">H", len(src)), src, struct.pack(">H", len(cid)), cid))


def tag(key: bytes, step: int, stamp_ns: int, q_pm_m3s: float, q_air_m3s: float, q_tm_m3s: float,
        source: str, sequence: int, controller_id: str) -> bytes:
    """HMAC-SHA256 of :func:`canonical_bytes` under ``key`` (32 bytes)."""
    return hmac.new(key, canonical_bytes(step, stamp_ns, q_pm_m3s, q_air_m3s, q_tm_m3s, source, sequence,
                                         controller_id), hashlib.sha256).digest()


@dataclass(frozen=True)
class Signed:
    """What a signer adds to a setpoint."""

    controller_id: str
    sequence: int
    auth_tag: bytes


def signer_start(key: bytes, signer_id: str, first_sequence: Optional[int],
                 what: str = "signer id") -> Tuple[bytes, int]:
    """What every signer starts from (this module's :class:`Signer` and the loop's
    ``loop_auth.LoopSigner``): its key, checked (ValueError under MIN_KEY_BYTES bytes; ``what``
    names the id in the error for an id of none or over MAX_ID_CHARS characters), and the sequence
    number before its first (``first_sequence`` - 1; by default the wall clock in nanoseconds)."""
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"a key needs at least {MIN_KEY_BYTES} bytes, got {len(key)}")
    if not signer_id or len(signer_id) > MAX_ID_CHARS:
        raise ValueError(f"{what} {signer_id[:MAX_ID_CHARS]!r}: 1 to {MAX_ID_CHARS} characters")
    return bytes(key), int(time.time_ns() if first_sequence is None else first_sequence) - 1


class Signer:
    """Signs a controller's setpoints: its id, its key, and a sequence number that only increases.

    The first sequence number is the wall clock in nanoseconds (``time.time_ns()``), so a restarted
    controller continues above the numbers it used before (as long as the wall clock does not go
    back), and each setpoint takes the next number.
    """

    def __init__(self, key: bytes, controller_id: str, first_sequence: Optional[int] = None):
        self._key, self.sequence = signer_start(key, controller_id, first_sequence, "controller id")
        self.controller_id = controller_id

    @classmethod
    def from_key_file(cls, path: str, controller_id: str, warn=None) -> "Signer":
        return cls(load_key(path, warn), controller_id)

    def sign(self, step: int, stamp_ns: int, q_pm_m3s: float, q_air_m3s: float, q_tm_m3s: float,
             source: str) -> Signed:
        """The fields to put on the setpoint (takes the next sequence number)."""
        self.sequence += 1
        return Signed(self.controller_id, self.sequence,
                      tag(self._key, step, stamp_ns, q_pm_m3s, q_air_m3s, q_tm_m3s, source, self.sequence,
                          self.controller_id))


# ------------------------------------------------------------------------------------ checking
#: refusal categories (the keys of the plant's refusal counts); the first ones are the authority's
OVERSIZED = "oversized_field"       # a string over its bound (not copied anywhere)
UNSIGNED = "unsigned"               # no controller id or no tag
UNKNOWN_CONTROLLER = "unknown_controller"
BAD_TAG = "bad_tag"                 # wrong key, or any signed field changed
REPLAYED = "replayed_sequence"      # a sequence number not above the last accepted one
WRONG_MODE = "not_in_command"       # a valid signer that does not command in the current mode
AUTHORITY_CATEGORIES = (OVERSIZED, UNSIGNED, UNKNOWN_CONTROLLER, BAD_TAG, REPLAYED, WRONG_MODE)


def check_bounds(source, controller_id, auth_tag) -> Optional[Tuple[str, str]]:
    """(category, text) if a field is over its bound or of the wrong type, else None. Reads only
    lengths and types: an oversized string is neither copied nor quoted."""
    if not isinstance(source, str) or len(source) > MAX_SOURCE_CHARS:
        n = len(source) if isinstance(source, str) else type(source).__name__
        return OVERSIZED, f"source of {n} characters (at most {MAX_SOURCE_CHARS})"
    if not isinstance(controller_id, str) or len(controller_id) > MAX_ID_CHARS:
        n = len(controller_id) if isinstance(controller_id, str) else type(controller_id).__name__
        return OVERSIZED, f"controller_id of {n} characters (at most {MAX_ID_CHARS})"
    if auth_tag is not None and len(auth_tag) not in (0, TAG_BYTES):
        return OVERSIZED, f"auth_tag of {len(auth_tag)} bytes (expected {TAG_BYTES})"
    return None


@dataclass
class Verifier:
    """The keys of the ids allowed to sign, and the last sequence number accepted from each.

    :meth:`check` decides without changing anything; :meth:`accept` records an applied setpoint's
    sequence number (call it only when the setpoint is applied, so that a refused one for another
    reason does not burn the number)."""

    keys: Dict[str, bytes]
    last_sequence: Dict[str, int] = field(default_factory=dict)

    def __post_init__(self):
        for cid, key in self.keys.items():
            if len(key) < MIN_KEY_BYTES:
                raise ValueError(f"key of {cid!r}: {len(key)} bytes, at least {MIN_KEY_BYTES} needed")

    def check(self, step: int, stamp_ns: int, q_pm_m3s: float, q_air_m3s: float, q_tm_m3s: float,
              source: str, sequence: int, controller_id: str, auth_tag: bytes,
              allowed: Optional[Tuple[str, ...]] = None,
              bounds_checked: bool = False) -> Optional[Tuple[str, str]]:
        """None if the tag verifies, the id is among ``allowed`` (default: every id with a key) and
        the sequence is new; else (category, text). Bounds are checked first (unless the caller
        did: ``bounds_checked``)."""
        if not bounds_checked:
            bad = check_bounds(source, controller_id, auth_tag)
            if bad is not None:
                return bad
        if not controller_id or not auth_tag:
            return UNSIGNED, "no controller_id / auth_tag: unsigned setpoints are not applied"
        key = self.keys.get(controller_id)
        if key is None:
            return UNKNOWN_CONTROLLER, f"controller_id {controller_id!r} has no key here"
        try:
            expected = tag(key, step, stamp_ns, q_pm_m3s, q_air_m3s, q_tm_m3s, source, sequence, controller_id)
        except (struct.error, ValueError, OverflowError, TypeError):
            return BAD_TAG, "a signed field is outside its wire type"
        if not hmac.compare_digest(expected, bytes(auth_tag)):
            return BAD_TAG, f"auth_tag does not verify for controller_id {controller_id!r} (wrong key or altered)"
        if allowed is not None and controller_id not in allowed:
            return WRONG_MODE, f"controller_id {controller_id!r} does not command now (commanding: " \
                               f"{', '.join(allowed) or 'nobody'})"
        last = self.last_sequence.get(controller_id)
        if last is not None and int(sequence) <= last:
            return REPLAYED, f"sequence {int(sequence)} not above the last accepted {last} of {controller_id!r}"
        return None

    def accept(self, controller_id: str, sequence: int) -> None:
        last = self.last_sequence.get(controller_id)
        if last is None or sequence > last:
            self.last_sequence[controller_id] = int(sequence)
