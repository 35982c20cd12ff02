"""The project's bag reader: rosbag2 directories or bare .mcap files, complete or truncated.

* A complete file (valid footer and summary) is read through its chunk index in log-time order.
* A file without a valid footer (recorder killed, disk full, copy cut short) is read linearly,
  chunk after chunk, up to the last complete record; ``reader.truncated`` is True and
  ``reader.problem`` says where it stopped.  Chunk CRCs are checked, so a half-written chunk is never
  returned as data.
* Anything that is not a readable ros2 bag raises :class:`BagError` whose message is one line,
  ``<file>: <problem>`` (empty, not MCAP, wrong schema, unreadable metadata.yaml, ...).

No ROS import: messages come back as CDR bytes (:class:`RawMessage`) or decoded with the
``mcap_ros2`` dynamic decoder from the definitions stored in the bag (:meth:`BagReader.decoded`).
"""
from __future__ import annotations

import contextlib
import io
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from sfc_contract.yamlio import loads_yaml

#: what the mcap library, its decompressors (zstd; lz4 raises RuntimeError) and the file system
#: raise on a file that is not a readable bag: a record cut short, a wrong length, a corrupt
#: chunk, bytes that are not UTF-8, an unreadable file. Anything else is a bug of this reader and
#: keeps its traceback.
BAD_FILE_ERRORS = (McapError, OSError, ValueError, struct.error, EOFError, zstandard.ZstdError,
                   RuntimeError)

MAGIC = b"\x89MCAP0\r\n"


class BagError(Exception):
    """A bag that cannot be read; str() is one line naming the file and the problem."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = " ".join(str(problem).split())
        super().__init__(f"{self.path}: {self.problem}")


@dataclass
class TopicInfo:
    name: str
    type: str
    count: int = 0
    serialization_format: str = "cdr"
    offered_qos_profiles: list = field(default_factory=list)
    type_hash: str = ""
    definition: str = ""
    channel_id: int = 0


@dataclass
class RawMessage:
    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) < 300 else text[:297] + "..."


def resolve_bag(path) -> tuple[Path | None, Path]:
    """(bag_dir or None, mcap file) for a bag directory or an .mcap file path."""
    p = Path(path)
    if not p.exists():
        raise BagError(p, "does not exist")
    if p.is_dir():
        meta = p / "metadata.yaml"
        files: list[Path] = []
        if meta.is_file():
            info = _load_metadata(meta)
            rel = info.get("relative_file_paths") or []
            if info.get("storage_identifier", "mcap") != "mcap":
                raise BagError(meta, f"storage_identifier is {info.get('storage_identifier')!r}, "
                                     "only mcap bags are supported")
            files = [p / r for r in rel]
            if len(files) > 1:
                raise BagError(meta, f"bag is split into {len(files)} files; only one-file bags "
                                     "are supported")
        if not files:
            files = sorted(p.glob("*.mcap"))
        if not files:
            raise BagError(p, "contains no metadata.yaml file list and no .mcap file")
        if not files[0].is_file():
            raise BagError(files[0], "listed in metadata.yaml but missing")
        return p, files[0]
    return None, p


def _load_metadata(meta: Path) -> dict:
    # strict (sfc_contract.yamlio): a duplicate key or an empty file is an error, not a guess
    try:
        doc = loads_yaml(meta.read_text(encoding="utf-8"), where="YAML")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise BagError(meta, f"is not readable YAML ({_one_line(exc)})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("rosbag2_bagfile_information"), dict):
        raise BagError(meta, "has no rosbag2_bagfile_information mapping")
    return doc["rosbag2_bagfile_information"]


class BagReader:
    """Open a bag (directory or .mcap); see the module docstring.

    Attributes: ``path`` (the .mcap), ``bag_dir``, ``metadata`` (metadata.yaml dict or None),
    ``topics`` (name -> TopicInfo), ``start_ns``, ``end_ns``, ``message_count``, ``complete``,
    ``truncated``, ``problem``.
    """

    def __init__(self, path, *, validate_crcs: bool = True):
        self.bag_dir, self.path = resolve_bag(path)
        self.validate_crcs = validate_crcs
        self.metadata = None
        if self.bag_dir is not None and (self.bag_dir / "metadata.yaml").is_file():
            self.metadata = _load_metadata(self.bag_dir / "metadata.yaml")
        self.truncated = False
        self.problem = ""
        self.complete = False
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._counts: dict[int, int] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self._decoders: dict[int, object] = {}
        self._indexed = False
        self._check_magic()
        if not self._open_indexed():
            self._scan()
        self.topics = self._build_topics()
        self._validate_schemas()
        self.warnings = self._metadata_warnings()

    # ------------------------------------------------------------------ metadata.yaml against the MCAP
    def _metadata_warnings(self) -> list[str]:
        """What metadata.yaml misses or gets wrong against the MCAP (the MCAP is what is read):
        no metadata.yaml in a bag directory, or message counts that differ from a complete
        MCAP's (a bag edited or copied in part)."""
        if self.bag_dir is None:
            return []
        meta = self.bag_dir / "metadata.yaml"
        if self.metadata is None:
            return [f"{meta}: missing; the bag is read from {self.path.name} alone (sfc repair "
                    f"{self.bag_dir} OUT writes a complete bag with its metadata)"]
        if self.truncated or (self.metadata.get("custom_data") or {}).get("sfc_finalized") == "false":
            return []            # a bag being written or cut: its metadata lags by design
        said = self.metadata.get("message_count")
        held = sum(t.count for t in self.topics.values())
        out = []
        if isinstance(said, int) and not isinstance(said, bool) and said != held:
            out.append(f"{meta}: message_count {said}, the MCAP holds {held} messages; the MCAP's "
                       "counts are used")
        for entry in self.metadata.get("topics_with_message_count") or []:
            if not isinstance(entry, dict):
                continue
            name = (entry.get("topic_metadata") or {}).get("name")
            count = entry.get("message_count")
            if name in self.topics and isinstance(count, int) and count != self.topics[name].count:
                out.append(f"{meta}: {name} has message_count {count}, the MCAP holds "
                           f"{self.topics[name].count}")
                break
        return out

    @property
    def run_end(self) -> dict:
        """How the run that recorded this bag ended, as the experiment API wrote it into
        metadata.yaml (:func:`sfc_bags.runend.record_run_end`): ``{"end": "completed" |
        "stopped" | "interrupted", "detail": ..., "verdict": ..., "restarts": [lines]}``, or {} (not written: a bag of
        ``sfc record`` or ``ros2 bag record``, or of a run killed outright)."""
        custom = (self.metadata or {}).get("custom_data") or {}
        if "sfc_run_end" not in custom:
            return {}
        return {"end": str(custom.get("sfc_run_end")), "detail": str(custom.get("sfc_run_end_detail", "")),
                "verdict": str(custom.get("sfc_run_verdict", "")),
                "restarts": [r for r in str(custom.get("sfc_run_restarts", "")).split("; ") if r]}

    # ------------------------------------------------------------------ opening
    def _check_magic(self) -> None:
        try:
            size = self.path.stat().st_size
            with open(self.path, "rb") as fh:
                head = fh.read(len(MAGIC))
        except OSError as exc:
            raise BagError(self.path, f"cannot be read ({_one_line(exc)})") from None
        if size == 0:
            raise BagError(self.path, "is empty (0 bytes), not an MCAP file")
        if head != MAGIC[: len(head)] or len(head) < len(MAGIC):
            if head == MAGIC[: len(head)]:
                raise BagError(self.path, f"is truncated inside the MCAP magic ({size} bytes)")
            raise BagError(self.path, f"is not an MCAP file (starts with {head[:8]!r}, expected "
                                      f"{MAGIC!r})")
        self.size = size

    def _open_indexed(self) -> bool:
        """Use the summary section if the file ends with a valid footer; False otherwise."""
        with open(self.path, "rb") as fh:
            fh.seek(max(0, self.size - 8))
            if fh.read(8) != MAGIC or self.size < 8 + 9 + 20 + 8:
                return False
            fh.seek(0)
            try:
                reader = SeekingReader(fh)
                header = reader.get_header()
                summary = reader.get_summary()
            except (McapError, EOFError, ValueError, OSError, KeyError, struct.error):
                return False
        if summary is None or summary.statistics is None or not summary.chunk_indexes:
            return False
        self.profile = header.profile
        self._schemas = dict(summary.schemas)
        self._channels = dict(summary.channels)
        stats = summary.statistics
        self._counts = dict(stats.channel_message_counts)
        if stats.message_count:
            self.start_ns, self.end_ns = stats.message_start_time, stats.message_end_time
        self.complete = True
        self._indexed = True
        return True

    def _records(self, fh) -> Iterator:
        """Records in file order with chunks left whole; stops at truncation (sets problem)."""
        reader = StreamReader(fh, emit_chunks=True, validate_crcs=False)
        chunk_no = 0
        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    chunk_no += 1
                    try:
                        inner = breakup_chunk(rec, validate_crc=self.validate_crcs)
                    except BAD_FILE_ERRORS as exc:  # CRC mismatch or bad compression
                        self._stop(f"chunk {chunk_no} at byte {fh.tell()} is corrupt "
                                   f"({_one_line(exc)})")
                        return
                    yield from inner
                else:
                    yield rec
                if isinstance(rec, Footer):
                    tail = fh.read(len(MAGIC) + 1)
                    if tail != MAGIC:
                        magic = "missing" if len(tail) < 8 else "invalid"
                        self._stop(f"truncated after the footer (end magic {magic}); "
                                   f"all {chunk_no} chunk(s) intact")
                    return
        except McapError as exc:
            where = fh.tell()
            self._stop(f"truncated at byte {where} of {self.size} after {chunk_no} complete "
                       f"chunk(s) ({type(exc).__name__}{': ' + _one_line(exc) if str(exc) else ''})")
        except (ValueError, UnicodeDecodeError, MemoryError, OverflowError, struct.error) as exc:
            self._stop(f"truncated or corrupt record after {chunk_no} complete chunk(s) at byte {fh.tell()} "
                       f"({_one_line(exc)})")

    def _stop(self, problem: str) -> None:
        self.truncated = True
        self.problem = problem

    def _scan(self) -> None:
        """Linear recovery scan (also used for files without index)."""
        self.truncated = False
        saw_footer = False
        with open(self.path, "rb") as fh:
            first = True
            for rec in self._records(fh):
                if first:
                    first = False
                    self.profile = getattr(rec, "profile", "")
                if isinstance(rec, Footer):
                    saw_footer = True
                elif isinstance(rec, Schema):
                    self._schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    self._channels[rec.id] = rec
                elif isinstance(rec, Message):
                    self._counts[rec.channel_id] = self._counts.get(rec.channel_id, 0) + 1
                    t = rec.log_time
                    self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
                    self.end_ns = t if self.end_ns is None else max(self.end_ns, t)
        if first:
            raise BagError(self.path, f"{self.problem or 'has no records after the MCAP magic'}; "
                                      "nothing to recover")
        if not self._counts and self.truncated:
            raise BagError(self.path, f"{self.problem}; no complete chunk with messages to recover")
        if not self.truncated and not saw_footer:
            self._stop("has no footer (not closed cleanly); read linearly")
        self.complete = not self.truncated

    def _build_topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        meta_topics = {}
        if self.metadata:
            for entry in self.metadata.get("topics_with_message_count") or []:
                tm = entry.get("topic_metadata", {}) if isinstance(entry, dict) else {}
                if "name" in tm:
                    meta_topics[tm["name"]] = tm
        for cid, ch in self._channels.items():
            schema = self._schemas.get(ch.schema_id)
            type_name = schema.name if schema else ""
            qos = []
            raw_qos = ch.metadata.get("offered_qos_profiles", "")
            if raw_qos:
                try:
                    qos = loads_yaml(raw_qos, where=f"channel {ch.topic} offered_qos_profiles")
                except ValueError:
                    qos = []
            tm = meta_topics.get(ch.topic, {})
            if tm and tm.get("type") and type_name and tm["type"] != type_name:
                raise BagError(self.path, f"wrong schema: topic {ch.topic} is {tm['type']} in "
                                          f"metadata.yaml but its MCAP schema is {type_name}")
            topics[ch.topic] = TopicInfo(
                name=ch.topic, type=type_name, count=self._counts.get(cid, 0),
                serialization_format=ch.message_encoding, offered_qos_profiles=qos,
                type_hash=ch.metadata.get("topic_type_hash", "") or tm.get("type_description_hash", ""),
                definition=schema.data.decode("utf-8", "replace") if schema else "",
                channel_id=cid)
        return topics

    def _validate_schemas(self) -> None:
        from mcap_ros2.decoder import DecoderFactory
        factory = DecoderFactory()
        for cid, ch in self._channels.items():
            schema = self._schemas.get(ch.schema_id)
            if ch.message_encoding != "cdr":
                raise BagError(self.path, f"wrong schema: topic {ch.topic} has message encoding "
                                          f"{ch.message_encoding!r}, expected 'cdr'")
            if schema is None:
                raise BagError(self.path, f"wrong schema: topic {ch.topic} has no schema "
                                          f"(schema id {ch.schema_id})")
            if schema.encoding != "ros2msg":
                raise BagError(self.path, f"wrong schema: topic {ch.topic} schema {schema.name!r} "
                                          f"has encoding {schema.encoding!r}, expected 'ros2msg'")
            try:
                # the vendored msg parser prints "Error with: ..." to stderr before it raises:
                # kept out of the one-line refusal
                with contextlib.redirect_stderr(io.StringIO()):
                    dec = factory.decoder_for("cdr", schema)
            except Exception as exc:    # its own exception classes (a vendored module): any is
                #                         a definition that does not parse
                raise BagError(self.path, f"wrong schema: definition of {schema.name} on "
                                          f"{ch.topic} does not parse ({_one_line(exc)})") from None
            self._decoders[cid] = dec

    # ----------------------------------------------------------------- messages
    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def duration_ns(self) -> int:
        return 0 if self.start_ns is None else self.end_ns - self.start_ns

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[RawMessage]:
        """Raw messages (CDR bytes) in log-time order, optionally filtered; end is inclusive."""
        wanted = set(topics) if topics is not None else None
        by_id = {t.channel_id: t for t in self.topics.values()}

        def keep(topic: str, t: int) -> bool:
            return ((wanted is None or topic in wanted) and (start_ns is None or t >= start_ns)
                    and (end_ns is None or t <= end_ns))

        if self._indexed:
            with open(self.path, "rb") as fh:
                reader = SeekingReader(fh, validate_crcs=self.validate_crcs)
                try:
                    for schema, ch, m in reader.iter_messages(
                            topics=list(wanted) if wanted is not None else None,
                            log_time_order=True):
                        if keep(ch.topic, m.log_time):
                            ti = by_id[ch.id]
                            yield RawMessage(ch.topic, ti.type, m.log_time, m.publish_time,
                                             m.sequence, m.data)
                except BAD_FILE_ERRORS as exc:
                    raise BagError(self.path, f"corrupt chunk ({_one_line(exc)})") from None
            return
        # truncated: file order (the recorder writes in receive order), sorted per chunk window
        with open(self.path, "rb") as fh:
            buf: list[RawMessage] = []
            for rec in self._records(fh):
                if isinstance(rec, Message):
                    ti = by_id.get(rec.channel_id)
                    if ti is not None and keep(ti.name, rec.log_time):
                        buf.append(RawMessage(ti.name, ti.type, rec.log_time, rec.publish_time,
                                              rec.sequence, rec.data))
            buf.sort(key=lambda r: r.log_time_ns)
            yield from buf

    def decode(self, msg: RawMessage):
        """Decode one RawMessage with the definition stored in the bag (mcap_ros2 dynamic)."""
        ti = self.topics[msg.topic]
        try:
            return self._decoders[ti.channel_id](msg.data)
        except Exception as exc:
            raise BagError(self.path, f"wrong schema: a message on {msg.topic} at "
                                      f"{msg.log_time_ns} ns does not decode as {ti.type} "
                                      f"({_one_line(exc)})") from None

    def decoded(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[tuple[RawMessage, object]]:
        for m in self.messages(topics, start_ns, end_ns):
            yield m, self.decode(m)


def open_bag(path, **kw) -> BagReader:
    """Open a bag or raise BagError (one line), also for what the mcap library raises on a bad
    file (BAD_FILE_ERRORS). Every other exception propagates with its traceback."""
    try:
        return BagReader(path, **kw)
    except BagError:
        raise
    except BAD_FILE_ERRORS as exc:  # still a bad file for the user
        raise BagError(path, f"cannot be read as a ros2 MCAP bag ({type(exc).__name__}: "
                             f"{_one_line(exc)})") from None
