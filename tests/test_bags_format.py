"""sfc_bags without ROS: definitions, writer layout, reader, truncation recovery, bad input."""
from __future__ import annotations

import io
import json
import time
from pathlib import Path

import pytest
import yaml
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader
from mcap.writer import Writer
from mcap_ros2._dynamic import serialize_dynamic

from sfc_bags import msgdefs
from sfc_bags.cli import analyze_main
from sfc_bags.reader import BagError, open_bag
from sfc_bags.writer import BagWriter, qos_dict

ROOT = Path(__file__).resolve().parents[1]
PREFIXES = (str(ROOT / "ros_ws" / "install"),)
OUTLET_T = "sfc_interfaces/msg/OutletMeasurement"
DIAG_T = "sfc_interfaces/msg/MpcDiagnostics"


def encoder(type_name):
    return serialize_dynamic(type_name, msgdefs.full_definition(type_name, PREFIXES))[type_name]


def outlet(k, d90=550e-6):
    return {"header": {"stamp": {"sec": 50 * k, "nanosec": 0}, "frame_id": "sfc_outlet"},
            "step": k, "t_pm_k": 316.0 + 0.01 * k, "t_tm_k": 316.1, "c_pm_kgkg": 0.18,
            "d10_m": 2e-4, "d50_m": 3e-4, "d90_m": d90, "particle_count": 100 + k}


def write_outlet_bag(path, n=500, chunk_size=2048, **kw):
    enc = encoder(OUTLET_T)
    w = BagWriter(path, chunk_size=chunk_size, ament_prefixes=PREFIXES, **kw)
    w.add_topic("/sfc/plant/outlet", OUTLET_T, [qos_dict(depth=10)])
    for k in range(n):
        w.write("/sfc/plant/outlet", enc(outlet(k)), 1_000_000_000 + k * 1_000_000,
                publish_time_ns=999_000_000 + k * 1_000_000, sequence=k + 1)
    return w


def test_full_definition_is_rosbag2_format():
    text = msgdefs.full_definition(DIAG_T, PREFIXES)
    root = (ROOT / "sfc_interfaces" / "msg" / "MpcDiagnostics.msg").read_text()
    assert text.startswith(root)
    sep = "\n" + "=" * 80 + "\n"
    blocks = text.split(sep)
    assert [b.splitlines()[0] for b in blocks[1:]] == ["MSG: std_msgs/Header",
                                                       "MSG: builtin_interfaces/Time"]
    parts = msgdefs.split_definition(text, DIAG_T)
    assert list(parts) == [DIAG_T, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"]
    assert "builtin_interfaces/Time stamp" in parts["std_msgs/msg/Header"]
    # every dependency appears exactly once, even when reached twice
    diag = msgdefs.full_definition("diagnostic_msgs/msg/DiagnosticArray", PREFIXES)
    heads = [b.splitlines()[0] for b in diag.split(sep)[1:]]
    assert sorted(heads) == sorted(set(heads)) and "MSG: diagnostic_msgs/KeyValue" in heads
    h = msgdefs.type_hash(OUTLET_T, PREFIXES)
    js = json.loads((ROOT / "ros_ws/install/share/sfc_interfaces/msg/OutletMeasurement.json").read_text())
    assert h.startswith("RIHS01_") and h == js["type_hashes"][0]["hash_string"]
    with pytest.raises(msgdefs.DefinitionNotFound, match="no_such_pkg/msg/Foo.msg"):
        msgdefs.full_definition("no_such_pkg/msg/Foo", PREFIXES)


def test_writer_layout_metadata_and_channels(tmp_path):
    w = write_outlet_bag(tmp_path / "run_a", n=500)
    assert w.chunks_flushed >= 5
    w.close()
    bag = tmp_path / "run_a"
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run_a_0.mcap"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run_a_0.mcap"]
    assert info["message_count"] == 500
    assert info["starting_time"]["nanoseconds_since_epoch"] == 1_000_000_000
    assert info["duration"]["nanoseconds"] == 499_000_000
    (t,) = info["topics_with_message_count"]
    assert t["message_count"] == 500
    tm = t["topic_metadata"]
    assert tm["type"] == OUTLET_T and tm["serialization_format"] == "cdr"
    assert tm["type_description_hash"] == msgdefs.type_hash(OUTLET_T, PREFIXES)
    assert tm["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert info["custom_data"]["sfc_mcap_chunk_compression"] == "zstd"
    assert info["custom_data"]["sfc_finalized"] == "true"
    # MCAP internals: ros2 profile, zstd chunks, schema = full definition, rosbag2 channel metadata
    recs = list(StreamReader(str(bag / "run_a_0.mcap"), emit_chunks=True).records)
    assert recs[0].profile == "ros2"
    chunks = [r for r in recs if isinstance(r, Chunk)]
    assert chunks and all(c.compression == "zstd" for c in chunks)
    r = open_bag(bag)
    assert r.complete and not r.truncated
    ti = r.topics["/sfc/plant/outlet"]
    assert ti.definition == msgdefs.full_definition(OUTLET_T, PREFIXES)
    assert ti.offered_qos_profiles == tm["offered_qos_profiles"]
    assert ti.type_hash == tm["type_description_hash"]
    msgs = list(r.messages())
    assert [m.sequence for m in msgs] == list(range(1, 501))
    assert msgs[3].publish_time_ns == 1_002_000_000 and msgs[3].log_time_ns == 1_003_000_000
    assert r.decode(msgs[7]).particle_count == 107
    from mcap.reader import make_reader
    with open(bag / "run_a_0.mcap", "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert yaml.safe_load(meta["rosbag2"]["serialized_metadata"])["message_count"] == 500


def test_rosbags_and_mcap_ros2_read_writer_output(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    write_outlet_bag(tmp_path / "b", n=50).close()
    with AnyReader([tmp_path / "b"], default_typestore=get_typestore(Stores.EMPTY)) as ar:
        got = [ar.deserialize(raw, c.msgtype) for c, _t, raw in ar.messages()]
    assert [g.step for g in got] == list(range(50))
    assert got[9].header.stamp.sec == 450 and got[9].t_pm_k == 316.0 + 0.01 * 9
    with open(tmp_path / "b" / "b_0.mcap", "rb") as fh:
        dec = [m.decoded_message for m in make_reader(
            fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert [d.particle_count for d in dec] == [100 + k for k in range(50)]


def test_time_based_flush_bounds_loss(tmp_path):
    w = write_outlet_bag(tmp_path / "c", n=3, chunk_size=1 << 20, flush_interval_s=0.05)
    time.sleep(0.08)
    assert w.maybe_flush()
    # the process "dies" here: copy the file as it is on disk
    data = (tmp_path / "c" / "c_0.mcap").read_bytes()
    (tmp_path / "c_copy.mcap").write_bytes(data)
    r = open_bag(tmp_path / "c_copy.mcap")
    assert r.truncated and r.message_count == 3
    meta = yaml.safe_load((tmp_path / "c" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == 3 and meta["custom_data"]["sfc_finalized"] == "false"
    w.close()


def mcap_recovery_count(data: bytes) -> int:
    """What mcap's own linear reader recovers before the file ends."""
    n = 0
    try:
        for rec in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if isinstance(rec, Message):
                n += 1
    except Exception:
        pass
    return n


def test_truncation_sweep_returns_only_complete_chunks(tmp_path):
    write_outlet_bag(tmp_path / "d", n=300, chunk_size=2048).close()
    data = (tmp_path / "d" / "d_0.mcap").read_bytes()
    cuts = sorted({int(len(data) * f) for f in (0.13, 0.31, 0.5, 0.77, 0.95, 0.99)} | {len(data) - 1})
    previous = 0
    for cut in cuts:
        f = tmp_path / f"cut_{cut}.mcap"
        f.write_bytes(data[:cut])
        r = open_bag(f)
        assert r.truncated and r.problem
        steps = [r.decode(m).step for m in r.messages()]
        assert steps == list(range(len(steps))), "recovered messages must be a gap-free prefix"
        assert len(steps) == mcap_recovery_count(data[:cut])
        assert len(steps) >= previous
        previous = len(steps)
    assert previous == 300  # cut inside the summary: every message is still there


@pytest.mark.parametrize("content,expect", [
    (b"", "is empty"),
    (b"\x89MCA", "truncated inside the MCAP magic"),
    (b"PK\x03\x04 this is a zip file, not a bag", "is not an MCAP file"),
    (b"\x89MCAP0\r\n", "nothing to recover"),
])
def test_bad_files_give_one_line_errors(tmp_path, content, expect, capsys):
    f = tmp_path / "bad.mcap"
    f.write_bytes(content)
    with pytest.raises(BagError) as ei:
        open_bag(f)
    msg = str(ei.value)
    assert expect in msg and str(f) in msg and "\n" not in msg
    assert analyze_main([str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(f) in err and expect in err


def test_wrong_schema_and_bad_metadata(tmp_path, capsys):
    f = tmp_path / "json.mcap"
    with open(f, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("Outlet", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/sfc/plant/outlet", "json", sid)
        w.add_message(cid, log_time=1, data=b'{"step": 1}', publish_time=1)
        w.finish()
    with pytest.raises(BagError, match="wrong schema: topic /sfc/plant/outlet has message encoding 'json'"):
        open_bag(f)
    assert analyze_main([str(f)]) == 2
    assert "wrong schema" in capsys.readouterr().err
    # a ros2msg schema whose text does not parse
    g = tmp_path / "garbage.mcap"
    with open(g, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("pkg/msg/X", "ros2msg", b"float64[[ x y z\n!!!")
        cid = w.register_channel("/x", "cdr", sid)
        w.add_message(cid, log_time=1, data=b"\x00\x01\x00\x00", publish_time=1)
        w.finish()
    with pytest.raises(BagError, match="does not parse"):
        open_bag(g)
    # contract topic with another type
    enc = encoder("sfc_interfaces/msg/FeedCondition")
    w = BagWriter(tmp_path / "swapped", ament_prefixes=PREFIXES)
    w.add_topic("/sfc/plant/outlet", "sfc_interfaces/msg/FeedCondition")
    w.write("/sfc/plant/outlet", enc({"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
                                      "w_cryst": 0.01, "c_in_kgkg": 0.19, "t_pm_in_k": 323.15,
                                      "t_tm_in_k": 323.15}), 5)
    w.close()
    assert analyze_main([str(tmp_path / "swapped")]) == 2
    err = capsys.readouterr().err
    assert "wrong schema: topic /sfc/plant/outlet has type sfc_interfaces/msg/FeedCondition" in err
    # unreadable metadata.yaml
    write_outlet_bag(tmp_path / "m", n=5).close()
    (tmp_path / "m" / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(BagError, match="metadata.yaml: is not readable YAML"):
        open_bag(tmp_path / "m")
    with pytest.raises(BagError, match="does not exist"):
        open_bag(tmp_path / "nope")


def test_writer_rejects_bad_use(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        BagWriter(tmp_path / "x", compression="bzip9")
    w = write_outlet_bag(tmp_path / "y", n=1)
    with pytest.raises(ValueError, match="already recorded as"):
        w.add_topic("/sfc/plant/outlet", "sfc_interfaces/msg/FeedCondition")
    with pytest.raises(KeyError, match="/not/added"):
        w.write("/not/added", b"", 1)
    w.close()
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / "y")
    with pytest.raises(ValueError, match="QoS reliability"):
        qos_dict(reliability="sometimes")


def test_messages_not_matching_their_schema(tmp_path, capsys):
    w = BagWriter(tmp_path / "mismatch", ament_prefixes=PREFIXES)
    w.add_topic("/sfc/plant/outlet", OUTLET_T)
    w.write("/sfc/plant/outlet", b"\x00\x01\x00\x00\x05\x00", 10)  # 6 bytes: far too short
    w.close()
    r = open_bag(tmp_path / "mismatch")
    with pytest.raises(BagError, match="does not decode as sfc_interfaces/msg/OutletMeasurement"):
        list(r.decoded())
    assert analyze_main([str(tmp_path / "mismatch")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "wrong schema" in err and "mismatch" in err


def _mutants(data: bytes, seed: int, n: int):
    """n damaged copies of an MCAP file: cut short, one bit flipped, 20 bytes overwritten, 64
    bytes zeroed (what a disk, a copy or a crash does), seeded."""
    import random

    rng = random.Random(seed)
    for _ in range(n):
        b = bytearray(data)
        kind = rng.choice(["cut", "bit", "bytes", "zeros"])
        if kind == "cut":
            b = b[:rng.randrange(len(b))]
        elif kind == "bit":
            j = rng.randrange(len(b))
            b[j] ^= 1 << rng.randrange(8)
        elif kind == "bytes":
            for _ in range(20):
                b[rng.randrange(len(b))] = rng.randrange(256)
        else:
            j = rng.randrange(len(b))
            b[j:j + 64] = bytes(64)
        yield kind, bytes(b)


def test_damaged_copies_of_a_bag_read_or_give_one_line(tmp_path, capsys):
    """Every damaged copy of the reference bag (zstd chunks: a corrupt chunk used to escape as
    zstandard.ZstdError) is read to its end or refused with BagError, and nothing else reaches
    stderr (the schema parser's prints included)."""
    ref = ROOT / "bags" / "reference"
    mcap_file = next(ref.glob("*.mcap"))
    data = mcap_file.read_bytes()
    refused = 0
    for i, (kind, damaged) in enumerate(_mutants(data, seed=3, n=160)):
        f = tmp_path / f"m{i}.mcap"
        f.write_bytes(damaged)
        try:
            r = open_bag(f)
            for m in r.messages():
                r.decode(m)
        except BagError as exc:
            refused += 1
            assert "\n" not in str(exc) and str(f) in str(exc), (kind, str(exc))
        f.unlink()
    assert capsys.readouterr().err == ""
    assert 0 < refused < 160          # the battery holds both kinds
