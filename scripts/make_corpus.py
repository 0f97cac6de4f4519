"""Generates rigidflow's malformed-input corpus (issue 9) into a folder, from valid logs:
a small synth log (`rigidflow synth --preset high --seed 5 --frames 4 --width 64
--height 48`) and the real ../shared/data/ros2-mcap-evo/nav2_turtlebot.mcap. Each case is
one MCAP file; manifest.json beside them gives, per case, the command to run and the
expected outcome (exit code, a substring of stderr, how many pairs the output holds, or
that no output file may exist). tests/corpus.rs runs it.

Message-level cases are re-written with Foxglove's MCAP writer and mcap-ros2-support's CDR
encoder (the same packages the project's cross-checks use); byte-level cases (truncation,
flips, CRCs, lying lengths, unknown compression) are surgery on the record layout of the
MCAP spec with the standard library only.

Run: $(scripts/pyenv.sh) scripts/make_corpus.py SYNTH.mcap NAV2.mcap OUT_DIR
"""
import json
import math
import struct
import sys
import zlib
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros2msg import definition  # noqa: E402

COLOR = "/camera/color/image_raw"
DEPTH = "/camera/aligned_depth_to_color/image_raw"
INFO = "/camera/color/camera_info"
INPUT_TOPICS = (COLOR, DEPTH, INFO, "/tf")
MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_DATA_END = 7, 8, 0x0B, 0x0F


# ---------------------------------------------------------------- reading and writing


class Msg:
    """One message: its topic, schema, log time and the decoded ROS object (mutable), or
    `raw` bytes that replace its CDR encoding."""

    def __init__(self, topic, schema_name, schema_data, log_time, obj):
        self.topic, self.schema_name, self.schema_data = topic, schema_name, schema_data
        self.schema_encoding, self.message_encoding = "ros2msg", "cdr"
        self.log_time, self.obj, self.raw = log_time, obj, None


def load(path, topics=INPUT_TOPICS):
    """The messages of `topics` (None: every topic) of a log, decoded, in log-time order."""
    out = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, obj in reader.iter_decoded_messages(log_time_order=True):
            if topics is None or channel.topic in topics:
                out.append(Msg(channel.topic, schema.name, schema.data, message.log_time, obj))
    return out


_ENCODERS = {}


def encode(m):
    if m.raw is not None:
        return m.raw
    key = (m.schema_name, m.schema_data)
    if key not in _ENCODERS:
        _ENCODERS[key] = serialize_dynamic(m.schema_name, m.schema_data.decode())[m.schema_name]
    return _ENCODERS[key](m.obj)


def write(path, msgs, compression=CompressionType.NONE, chunk_size=8192):
    """Writes messages with Foxglove's writer: small chunks so a file has several."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression)
        w.start(profile="ros2", library="rigidflow corpus")
        schemas, channels = {}, {}
        for m in msgs:
            skey = (m.schema_name, m.schema_encoding, m.schema_data)
            if skey not in schemas:
                schemas[skey] = w.register_schema(m.schema_name, m.schema_encoding, m.schema_data)
            ckey = (m.topic, m.message_encoding, schemas[skey])
            if ckey not in channels:
                channels[ckey] = w.register_channel(m.topic, m.message_encoding, schemas[skey])
            w.add_message(channels[ckey], m.log_time, encode(m), m.log_time)
        w.finish()


def frames(msgs, topic):
    return [m for m in msgs if m.topic == topic]


def set_stamp(m, ns):
    m.log_time = ns
    m.obj.header.stamp.sec, m.obj.header.stamp.nanosec = ns // 10**9, ns % 10**9


# ---------------------------------------------------------------- byte-level layout


def u32(b, at):
    return struct.unpack_from("<I", b, at)[0]


def u64(b, at):
    return struct.unpack_from("<Q", b, at)[0]


def top_records(b):
    """(offset, opcode, content length) of every top-level record, up to the footer."""
    out, off = [], 8
    while off + 9 <= len(b):
        op, ln = b[off], u64(b, off + 1)
        out.append((off, op, ln))
        if op == OP_FOOTER:
            break
        off += 9 + ln
    return out


class Chunk:
    """Offsets inside one top-level chunk record."""

    def __init__(self, b, off):
        self.off = off
        c = off + 9
        self.usize_at = c + 16
        self.crc_at = c + 24
        self.comp_len_at = c + 28
        n = u32(b, self.comp_len_at)
        self.compression = bytes(b[c + 32:c + 32 + n]).decode()
        self.records_len_at = c + 32 + n
        self.records_at = self.records_len_at + 8
        self.records_len = u64(b, self.records_len_at)
        # inner (offset, opcode, length) for uncompressed chunks
        self.inner = []
        if not self.compression:
            p, end = self.records_at, self.records_at + self.records_len
            while p + 9 <= end:
                self.inner.append((p, b[p], u64(b, p + 1)))
                p += 9 + u64(b, p + 1)


def zstd_inner_record_huge(zbase, zch):
    """`zbase` with the first record inside its zstd chunk claiming 2^62 bytes."""
    import zstandard
    b = bytearray(zbase)
    comp = bytes(b[zch.records_at:zch.records_at + zch.records_len])
    records = bytearray(zstandard.ZstdDecompressor().decompress(comp, max_output_size=1 << 30))
    struct.pack_into("<Q", records, 1, 1 << 62)
    for level in range(1, 20):
        packed = zstandard.ZstdCompressor(level=level).compress(bytes(records))
        pad = len(comp) - len(packed) - 8
        if pad >= 0:
            # A skippable frame (magic 0x184D2A50, then its length) fills the rest.
            packed += struct.pack("<II", 0x184D2A50, pad) + bytes(pad)
            break
    else:
        raise SystemExit("the patched zstd chunk does not fit its old length")
    b[zch.records_at:zch.records_at + zch.records_len] = packed
    struct.pack_into("<I", b, zch.crc_at, 0)  # no uncompressed CRC: only the length lies
    return fix_crcs(b)


def chunks(b):
    return [Chunk(b, off) for off, op, _ in top_records(b) if op == OP_CHUNK]


def channel_topics(b):
    """channel id -> topic, from the top-level channel records."""
    out = {}
    for off, op, _ in top_records(b):
        if op == OP_CHANNEL:
            cid = struct.unpack_from("<H", b, off + 9)[0]
            n = u32(b, off + 13)
            out[cid] = bytes(b[off + 17:off + 17 + n]).decode()
    return out


def first_message(b, topic):
    """(chunk, inner offset) of the first message of `topic` in an uncompressed file."""
    ids = [cid for cid, t in channel_topics(b).items() if t == topic]
    for ch in chunks(b):
        for p, op, _ in ch.inner:
            if op == OP_MESSAGE and struct.unpack_from("<H", b, p + 9)[0] in ids:
                return ch, p
    raise SystemExit(f"no message of {topic}")


def footer(b):
    off = len(b) - 8 - 29
    assert b[off] == OP_FOOTER
    return off


def summary_start(b):
    return u64(b, footer(b) + 9)


def fix_crcs(b):
    """Recomputes chunk, data-end and summary CRCs after an edit that is meant to pass them."""
    for ch in chunks(b):
        if not ch.compression:
            data = bytes(b[ch.records_at:ch.records_at + ch.records_len])
            struct.pack_into("<I", b, ch.crc_at, zlib.crc32(data))
    for off, op, _ in top_records(b):
        if op == OP_DATA_END:
            struct.pack_into("<I", b, off + 9, zlib.crc32(bytes(b[:off])))
    f = footer(b)
    s = summary_start(b)
    if s:
        struct.pack_into("<I", b, f + 25, zlib.crc32(bytes(b[s:f + 25])))
    return b


def replace_all(b, old, new):
    assert len(old) == len(new)
    out = bytes(b).replace(old, new)
    assert out != bytes(b), f"{old!r} not found"
    return bytearray(out)


# ---------------------------------------------------------------- cases

ANY = {"min": 0}

# Expectations judged after running the tool (see each case's `why`); `pairs` may be
# {"min": k} where the outcome of a flip depends on which record it hits.
JUDGED = {
    "trunc_at_1_of_3": {"pairs": 0}, "trunc_at_1_of_2": {"pairs": 1}, "trunc_at_2_of_3": {"pairs": 1},
    "trunc_inside_chunk_records": {"pairs": 3},
    # The hidden depth message shifts the ones after it: each frame from there on is
    # reported (not the message the scan found there, or never met) and skipped.
    "index_lies_about_topics": {"exit": 3, "pairs": 0},
    # A damaged chunk is reported and skipped; the chunk index leads on to the rest.
    "flip_in_image_pixels": {"stderr": ["{file}", "data loss"]},
    "flip_inner_opcode": {"exit": 0, "stderr": [], "pairs": 2},
    "flip_chunk_compression_len": {"pairs": 2, "stderr": ["{file}", "data loss"]},
    # The index entry points at a wrong offset: that chunk is reported and lost (its
    # records are not looked for by a linear scan), the others are read.
    "flip_chunk_index_offset": {"exit": 3, "pairs": 2, "stderr": ["{file}", "data loss"]},
    "flip_footer_summary_start": {"stderr": [], "exit": [0, 3], "pairs": 3},
    "flip_spread_0": {"exit": [1, 3], "pairs": ANY},
    "flip_spread_1": {"stderr": [], "exit": 0, "pairs": 3},
    "flip_spread_2": {"exit": 3, "pairs": {"min": 2}},
    "flip_spread_3": {"exit": 3, "pairs": {"min": 2}},
    "flip_spread_4": {"exit": 3, "pairs": {"min": 1}},
    "flip_spread_5": {"exit": 3, "pairs": ANY},
    "flip_spread_6": {"exit": 3, "pairs": ANY},
    "flip_spread_7": {"exit": [1, 3], "stderr": ["{file}", "damaged"], "pairs": ANY},
    "crc_chunk_wrong": {"pairs": 2, "stderr": ["{file}", "CRC mismatch"]},
    "crc_data_end_wrong": {"stderr": [], "exit": [0, 3], "pairs": 3},
    "crc_summary_wrong": {"stderr": [], "exit": [0, 3], "pairs": 3},
    "crc_zstd_chunk_wrong": {"exit": 1, "pairs": None},
    "len_message_huge": {"exit": [1, 3], "stderr": ["{file}", "more than the chunk has left"], "pairs": ANY},
    "len_message_short": {"exit": [1, 3], "pairs": ANY},
    "len_chunk_huge": {"stderr": [], "exit": [0, 3], "pairs": 3},
    "len_chunk_records_huge": {"exit": 3, "stderr": ["{file}", "damaged"], "pairs": 2},
    "len_zstd_uncompressed_huge": {"exit": 1, "stderr": ["{file}", "decompress"], "pairs": None},
    "len_zstd_uncompressed_small": {"exit": 1, "stderr": ["{file}", "decompress"], "pairs": None},
    "len_zstd_inner_record_huge": {"exit": 1, "stderr": ["{file}", "more than the chunk has left"], "pairs": None},
    "len_schema_name_huge": {"exit": 3, "stderr": ["{file}", "data loss"], "pairs": 3},
    "count_statistics_lie": {"stderr": [], "exit": 0, "stdout": ["messages: 16 "], "pairs": None},
    "len_summary_start_past_end": {"stderr": [], "exit": [0, 3], "pairs": 3},
    # An undecodable message is skipped at scan time and reported (exit 3); the frames
    # around it pair with each other, as they would in a recording that dropped a frame.
    "cdr_data_length_huge": {"exit": 3, "stderr": ["{file}", "does not decode", "message 0"], "pairs": 2},
    "cdr_truncated": {"exit": 3, "stderr": ["{file}", "does not decode", "message 0"], "pairs": 2},
    "cdr_string_length_huge": {"exit": 3, "stderr": ["{file}", "does not decode", "message 1"], "pairs": 2},
    "cdr_empty": {"exit": 3, "stderr": ["{file}", "does not decode", "message 2"], "pairs": 2},
    "compression_unknown": {"exit": 1, "pairs": None},
    "compression_unknown_zstd_renamed": {"exit": 1, "pairs": None},
    # Image topics the tool cannot decode are named with the reason in the discovery error.
    "schema_encoding_unknown": {"exit": 1, "stderr": ["{file}", "xyzmsg"], "pairs": None},
    "message_encoding_unknown": {"exit": 1, "stderr": ["{file}", "/camera/color/image_raw", "cbor"]},
    "color_encoding_unknown": {"exit": 1, "pairs": None, "stderr": ["{file}", "/camera/color/image_raw", "yuv422"]},
    "depth_encoding_unknown": {"exit": 1, "pairs": None, "stderr": ["{file}", "64FC1"]},
    "color_width_lie": {"pairs": 1}, "color_height_lie": {"pairs": 1},
    "depth_step_short": {"pairs": 2}, "depth_zero_size": {"pairs": 1}, "depth_huge": {"pairs": 2},
    "depth_nan_some": {"stderr": ["pose failures 0"]},
    "depth_inf_some": {"stderr": ["pose failures 0"]},
    "depth_negative_some": {"stderr": ["pose failures 0"]},
    "depth_nan_all": {"exit": 0, "stderr": ["pose failures 3"], "pairs": 3},
    "depth_zero_all": {"exit": 0, "stderr": ["pose failures 3"], "pairs": 3},
    "depth_huge_values": {"exit": 0, "stderr": ["pose failures 3"], "pairs": 3},
    "caminfo_fx_zero": {"exit": 3, "stderr": ["{file}", INFO, "message 0", "invalid K"], "pairs": 0},
    "caminfo_k_nan": {"exit": 3, "stderr": ["{file}", INFO, "message 0", "invalid K"], "pairs": 0},
    "caminfo_k_all_zero": {"exit": 3, "stderr": ["{file}", INFO, "message 0", "invalid K"], "pairs": 0},
    "caminfo_fy_negative": {"exit": 3, "stderr": ["{file}", INFO, "message 0", "invalid K"], "pairs": 0},
    "caminfo_size_mismatch": {"exit": 3, "stderr": ["{file}", INFO, "640×480"], "pairs": 0},
    "stamps_nonmonotonic": {"exit": 0, "stderr": [], "pairs": 3},
    # The second frame of a repeated stamp is skipped with a line naming it (exit 3).
    "stamps_duplicated": {"exit": 3, "stderr": ["{file}", "repeats the previous frame"], "pairs": 2},
    "stamps_depth_50ms_late": {"exit": 0, "stderr": [], "pairs": 2,
                               "why": "depth k is 17 ms from colour k+1 (within --max-dt-ms 20): associate.py "
                                      "pairs those, 2 pairs"},
    "color_depth_sizes_differ": {"exit": 3, "stderr": ["{file}", DEPTH, "registered"], "pairs": 0},
    "one_depth_other_size": {"exit": 3, "stderr": ["{file}", DEPTH, "message 2", "registered"], "pairs": 1},
    "single_frame": {"exit": 0, "stderr": [], "pairs": 0},
    "no_messages": {"exit": 1, "stderr": ["{file}", "no image topics"]},
    "nav2_flip_0_inspect": {"exit": 1}, "nav2_flip_1_inspect": {"exit": 1}, "nav2_flip_2_inspect": {"exit": 1},
    "nav2_flip_3_inspect": {"stderr": [], "exit": 0},
}

PROCESS = ["process", "{case}", "-o", "{out}", "--rigidity", "none"]
# Every `process` case also runs with each of these in place of `--rigidity none`
# (tests/corpus.rs): no hang, no panic, no silent success on damage, only valid outputs.
MODES = [["--flow", "gt", "--rigidity", "none"], ["--rigidity", "rtn"], ["--rigidity", "gt"],
         ["--flow", "gt", "--rigidity", "gt"]]
GT_FLOW, GT_FLOW_BACK, GT_RIGIDITY = "/gt/optical_flow", "/gt/optical_flow_backward", "/gt/rigidity"
GT_BOTH = ["process", "{case}", "-o", "{out}", "--flow", "gt", "--rigidity", "gt"]
INSPECT = ["inspect", "{case}"]


def main():
    synth, nav2, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
    out.mkdir(parents=True, exist_ok=True)
    cases = []

    def case(name, data, exit, stderr, pairs=None, why="", args=PROCESS, known_defect=None,
             finite_motion=False):
        """Writes one case. `pairs`: pairs the output must hold (None: no output file may
        exist). `stderr`: substrings the error output must contain ("{file}" = case file
        name)."""
        fname = f"{name}.mcap"
        if isinstance(data, (bytes, bytearray)):
            (out / fname).write_bytes(bytes(data))
        else:
            write(out / fname, data)
        entry = {"name": name, "file": fname, "args": list(args), "exit": exit,
                 "stderr": [s.replace("{file}", fname) for s in stderr],
                 "pairs": pairs, "why": why}
        if finite_motion:
            entry["finite_motion"] = True
        if known_defect:
            entry["known_defect"] = known_defect
        cases.append(entry)

    base_msgs = load(synth)
    write(out / "base.mcap", base_msgs)  # uncompressed, several chunks
    base = bytearray((out / "base.mcap").read_bytes())
    (out / "base.mcap").unlink()
    case("valid_base", base, 0, [], pairs=3, why="the uncompressed re-write of the synth log is valid: 3 pairs")
    # The zstd cases damage a log that is one zstd chunk (rigidflow synth writes a chunk
    # per frame and keeps its ground truth apart): the input topics, re-written so.
    write(out / "zbase.tmp", base_msgs, compression=CompressionType.ZSTD, chunk_size=1 << 30)
    zbase = bytearray((out / "zbase.tmp").read_bytes())
    (out / "zbase.tmp").unlink()
    assert len(chunks(zbase)) == 1
    n = len(base)
    recs = top_records(base)
    chs = chunks(base)
    s_start = summary_start(base)
    data_end = [off for off, op, _ in recs if op == OP_DATA_END][0]
    header_off = recs[0][0]

    # ---- truncation
    def cut(name, at, exit, stderr, pairs, why, args=PROCESS, src=None, **kw):
        case(name, (src or base)[:at], exit, stderr, pairs, args=args, why=why, **kw)

    lost = ["{file}", "data loss"]
    cut("trunc_empty", 0, 1, ["{file}", "not an MCAP file"], None, "an empty file is not MCAP")
    cut("trunc_in_magic", 3, 1, ["{file}", "not an MCAP file"], None, "3 bytes of magic")
    cut("trunc_after_magic", 8, 1, ["{file}"], None, "magic only: no header, nothing to read")
    cut("trunc_in_header", header_off + 12, 1, ["{file}"], None, "cut inside the header record")
    cut("trunc_in_first_chunk", chs[0].off + 40, 1, ["{file}"], None,
        "cut inside the first chunk: no image readable")
    for k, frac in ((1, 3), (1, 2), (2, 3)):
        at = n * k // frac
        cut(f"trunc_at_{k}_of_{frac}", at, 3, lost, "SEE", f"cut at {k}/{frac} of the file: chunks before it are read")
    cut("trunc_inside_chunk_records", chs[-1].records_at + 100, 3, lost, "SEE",
        "cut inside the last chunk's records: earlier chunks are read")
    cut("trunc_before_data_end", data_end, 3, lost, 3,
        "every chunk complete, no data-end or summary: all read by linear scan, but the file is damaged")
    cut("trunc_in_summary", s_start + (footer(base) - s_start) // 2, 3, lost, 3,
        "cut inside the summary: all chunks are readable by scanning")
    cut("trunc_before_footer", footer(base), 3, lost, 3, "summary complete, footer missing")
    cut("trunc_in_footer", footer(base) + 10, 3, lost, 3, "footer cut")
    cut("trunc_before_end_magic", n - 8, 3, lost, 3, "closing magic missing")
    cut("trunc_last_byte", n - 1, 3, lost, 3, "one byte of the closing magic missing")
    cut("trunc_inspect_half", n // 2, 3, ["{file}", "data loss", "messages ("], None,
        "inspect of a half file reports how much it read", args=INSPECT)
    zn = len(zbase)
    cut("trunc_zstd_half", zn // 2, 1, ["{file}"], None,
        "a log that is one zstd chunk: cut in half, nothing is readable", src=zbase)
    cut("trunc_zstd_in_summary", summary_start(zbase) + 30, 3, lost, 3,
        "zstd log cut inside its summary: the one chunk is complete", src=zbase)

    # ---- flipped bytes
    ch, p = first_message(base, COLOR)
    b = bytearray(base)
    b[p + 9 + 30 + 200] ^= 0xFF  # inside the first colour image's pixels
    case("flip_in_image_pixels", b, 3, ["{file}", "CRC"], 2,
         "the chunk CRC no longer matches: that chunk (first colour frame) is dropped, 2 pairs remain")
    b2 = bytearray(b)
    struct.pack_into("<I", b2, ch.crc_at, 0)
    case("flip_in_image_pixels_no_crc", b2, 0, [], 3,
         "CRC 0 means 'not computed' in the MCAP spec: a changed pixel is undetectable, 3 pairs")
    b = bytearray(base)
    b[p] = 0x55  # the message's opcode inside the chunk becomes unknown
    fix_crcs(b)
    case("flip_inner_opcode", b, "SEE", ["{file}"], "SEE",
         "an unknown opcode inside a chunk is skipped as an unknown record (spec): its message is lost")
    b = bytearray(base)
    b[ch.comp_len_at] ^= 0x01  # compression string length 0 -> 1
    case("flip_chunk_compression_len", b, 3, lost, "SEE", "a chunk header field damaged")
    b = bytearray(base)
    b[0] ^= 0xFF
    case("flip_magic", b, 1, ["{file}", "not an MCAP file"], None, "first magic byte flipped")
    b = bytearray(base)
    ci = [off for off, op, _ in top_records(base) if op == OP_CHUNK_INDEX][1]
    b[ci + 9 + 16] ^= 0x40  # chunk_start_offset of the second chunk index
    case("flip_chunk_index_offset", b, "SEE", ["{file}"], "SEE",
         "a chunk index points to the wrong place: the summary CRC fails, the tool must scan")
    b = bytearray(base)
    b[footer(base) + 9] ^= 0x10  # summary_start
    case("flip_footer_summary_start", b, "SEE", ["{file}"], "SEE", "footer's summary offset damaged")
    for k in range(8):
        b = bytearray(base)
        at = 8 + (k * 104729 + 7919) % (n - 16)
        b[at] ^= 0xFF
        case(f"flip_spread_{k}", b, "SEE", ["{file}"], "SEE", f"one byte flipped at {at}")

    # ---- CRC mismatches with the data intact
    b = bytearray(base)
    struct.pack_into("<I", b, chs[1].crc_at, u32(base, chs[1].crc_at) ^ 1)
    case("crc_chunk_wrong", b, 3, ["{file}", "CRC"], "SEE", "second chunk's CRC off by one bit")
    b = bytearray(base)
    struct.pack_into("<I", b, data_end + 9, u32(base, data_end + 9) ^ 1)
    case("crc_data_end_wrong", b, "SEE", ["{file}"], "SEE", "data-section CRC wrong")
    b = bytearray(base)
    struct.pack_into("<I", b, footer(base) + 25, u32(base, footer(base) + 25) ^ 1)
    case("crc_summary_wrong", b, "SEE", ["{file}"], "SEE", "summary CRC wrong: the index is not to be trusted")
    zch = chunks(zbase)[0]
    b = bytearray(zbase)
    struct.pack_into("<I", b, zch.crc_at, u32(zbase, zch.crc_at) ^ 1)
    case("crc_zstd_chunk_wrong", b, "SEE", ["{file}", "CRC"], "SEE", "the zstd chunk's CRC wrong")

    # ---- lying lengths and counts
    b = bytearray(base)
    struct.pack_into("<Q", b, p + 1, 1 << 62)
    fix_crcs(b)
    case("len_message_huge", b, "SEE", ["{file}"], "SEE", "a message record claims 2^62 bytes")
    b = bytearray(base)
    struct.pack_into("<Q", b, p + 1, 3)
    fix_crcs(b)
    case("len_message_short", b, "SEE", ["{file}"], "SEE", "a message record shorter than its fixed fields")
    b = bytearray(base)
    struct.pack_into("<Q", b, chs[1].off + 1, (1 << 63) - 1)
    case("len_chunk_huge", b, "SEE", ["{file}"], "SEE", "a chunk record claims 2^63 bytes")
    b = bytearray(base)
    struct.pack_into("<Q", b, chs[1].records_len_at, 1 << 40)
    case("len_chunk_records_huge", b, "SEE", ["{file}"], "SEE", "a chunk's records field claims 1 TiB")
    b = bytearray(zbase)
    struct.pack_into("<Q", b, zch.usize_at, 1 << 40)
    case("len_zstd_uncompressed_huge", b, "SEE", ["{file}"], "SEE",
         "a zstd chunk claims 1 TiB uncompressed: must not be allocated")
    b = bytearray(zbase)
    struct.pack_into("<Q", b, zch.usize_at, 100)
    case("len_zstd_uncompressed_small", b, "SEE", ["{file}"], "SEE", "a zstd chunk claims 100 bytes uncompressed")
    # Found by tests/fuzz.rs (mcap_log): a record inside a zstd chunk that claims 2^62
    # bytes made mcap's chunk reader reserve that much (abort). The patched records are
    # recompressed and padded to the chunk's compressed length with a skippable frame,
    # so only the inner length lies.
    case("len_zstd_inner_record_huge", zstd_inner_record_huge(zbase, zch), "SEE",
         ["{file}"], "SEE", "a message record inside a zstd chunk claims 2^62 bytes")
    b = bytearray(base)
    sch = [off for off, op, _ in recs if op == OP_SCHEMA][0]
    struct.pack_into("<I", b, sch + 9 + 2, 0xFFFFFFF0)  # schema name length
    case("len_schema_name_huge", b, "SEE", ["{file}"], "SEE", "a schema's name length is 4 GiB")
    b = bytearray(base)
    st = [off for off, op, _ in top_records(base) if op == OP_STATISTICS][0]
    struct.pack_into("<Q", b, st + 9, 10**12)  # message_count
    fix_crcs(b)
    case("count_statistics_lie", b, "SEE", ["{file}"], "SEE", "statistics claim 10^12 messages (CRC fixed)",
         args=INSPECT)
    b = bytearray(base)
    struct.pack_into("<Q", b, footer(base) + 9, n * 10)
    case("len_summary_start_past_end", b, "SEE", ["{file}"], "SEE", "footer's summary offset beyond the end")

    # ---- CDR-level lies (whole message re-written, CRCs valid)
    msgs = load(synth)
    c0 = frames(msgs, COLOR)[0]
    enc = encode(c0)
    nbytes = len(c0.obj.data)
    raw = bytearray(enc)
    struct.pack_into("<I", raw, len(raw) - nbytes - 4, 0x7FFFFFFF)
    c0.raw = bytes(raw)
    case("cdr_data_length_huge", msgs, 3, ["{file}", COLOR, "message"], 2,
         "colour frame 0's data sequence claims 2 GiB: that frame is skipped")
    msgs = load(synth)
    c0 = frames(msgs, COLOR)[0]
    c0.raw = encode(c0)[: len(encode(c0)) // 2]
    case("cdr_truncated", msgs, 3, ["{file}", COLOR, "message"], 2, "colour frame 0's CDR cut in half")
    msgs = load(synth)
    d1 = frames(msgs, DEPTH)[1]
    raw = bytearray(encode(d1))
    struct.pack_into("<I", raw, 4 + 8, 0xFFFFFFF0)  # header.frame_id string length
    d1.raw = bytes(raw)
    case("cdr_string_length_huge", msgs, 3, ["{file}", DEPTH, "message"], "SEE",
         "depth frame 1's frame_id claims 4 GiB")
    msgs = load(synth)
    frames(msgs, COLOR)[2].raw = b""
    case("cdr_empty", msgs, 3, ["{file}", COLOR, "message"], "SEE", "colour frame 2 is an empty message")

    # ---- unknown compression and encodings
    write(out / "lz4.tmp", load(synth), compression=CompressionType.LZ4)
    lz = bytearray((out / "lz4.tmp").read_bytes())
    (out / "lz4.tmp").unlink()
    b = replace_all(lz, b"\x03\x00\x00\x00lz4", b"\x03\x00\x00\x00xz9")
    fix_crcs(b)
    case("compression_unknown", b, "SEE", ["{file}", "xz9"], "SEE", "every chunk in compression `xz9`")
    b = bytearray(zbase)
    b = replace_all(b, b"\x04\x00\x00\x00zstd", b"\x04\x00\x00\x00brot")
    fix_crcs(b)
    case("compression_unknown_zstd_renamed", b, "SEE", ["{file}", "brot"], "SEE", "the chunk in compression `brot`")
    # A chunk index whose message-index map names another topic than the chunk holds:
    # the RGB-D pass trusts the map to skip chunks, so it misses that depth message and
    # must notice that the next one is not the message the scan found at that place.
    b = bytearray(base)
    ids = {t: c for c, t in channel_topics(b).items()}
    only_depth = [off for off, op, _ in top_records(b) if op == OP_CHUNK_INDEX
                  and u32(b, off + 9 + 32) == 10
                  and struct.unpack_from("<H", b, off + 9 + 36)[0] == ids[DEPTH]]
    assert len(only_depth) >= 2, "chunks holding only a depth message"
    struct.pack_into("<H", b, only_depth[1] + 9 + 36, ids[INFO])  # the second frame's
    fix_crcs(b)
    case("index_lies_about_topics", b, "SEE", ["{file}", "message index is inconsistent"], "SEE",
         "a chunk index says its chunk holds camera info, not the depth message it holds")
    msgs = load(synth)
    for m in msgs:
        if m.schema_name == "sensor_msgs/msg/Image":
            m.schema_encoding = "xyzmsg"
    case("schema_encoding_unknown", msgs, "SEE", ["{file}", "xyzmsg"], None, "image schemas in encoding `xyzmsg`")
    msgs = load(synth)
    for m in msgs:
        if m.topic == COLOR:
            m.message_encoding = "cbor"
    case("message_encoding_unknown", msgs, "SEE", ["{file}", COLOR, "cbor"], None,
         "the colour channel's message encoding is `cbor`")

    # ---- image geometry that does not match the data
    def img_case(name, topic, idx, edit, exit, pairs, why, stderr=None, **kw):
        msgs = load(synth)
        targets = frames(msgs, topic) if idx is None else [frames(msgs, topic)[idx]]
        for m in targets:
            edit(m.obj)
        case(name, msgs, exit, stderr if stderr is not None else ["{file}", topic, "message"], pairs, why=why, **kw)

    def setf(**kv):
        def f(o):
            for k, v in kv.items():
                setattr(o, k, v)
        return f

    img_case("color_step_short", COLOR, 0, setf(step=64 * 3 - 1), 3, 2, "step < width*3")
    img_case("color_step_long", COLOR, 0, setf(step=64 * 3 + 16), 3, 2, "step > data allows")
    img_case("color_width_lie", COLOR, 1, setf(width=65), 3, "SEE", "width 65 with 64-wide data")
    img_case("color_height_lie", COLOR, 1, setf(height=96), 3, "SEE", "height 96 with 48 rows of data")
    img_case("color_data_short", COLOR, 3, lambda o: setattr(o, "data", bytes(o.data)[:1000]), 3, 2,
             "data 1000 bytes for 64x48 rgb8")
    img_case("color_zero_size", COLOR, 0, setf(width=0, height=0, step=0, data=b""), 3, 2, "0x0 colour image")
    img_case("color_huge", COLOR, 0, setf(width=100000, height=100000, step=300000), 3, 2,
             "100000x100000 declared, 9 KB of data: checked before any allocation")
    img_case("color_u32_max", COLOR, 0, setf(width=0xFFFFFFFF, height=0xFFFFFFFF, step=0xFFFFFFFD), 3, 2,
             "u32::MAX sizes: step*height overflows 32 bits")
    img_case("color_encoding_unknown", COLOR, None, setf(encoding="yuv422"), 3, 0,
             "every colour frame `yuv422`", stderr=["{file}", COLOR, "message", "yuv422"])
    img_case("depth_step_short", DEPTH, 0, setf(step=10), 3, "SEE", "depth step 10")
    img_case("depth_zero_size", DEPTH, 2, setf(width=0, height=0, step=0, data=b""), 3, "SEE", "0x0 depth")
    img_case("depth_huge", DEPTH, 0, setf(width=100000, height=100000, step=400000), 3, "SEE",
             "100000x100000 declared depth")
    img_case("depth_encoding_unknown", DEPTH, None, setf(encoding="64FC1"), 3, 0,
             "every depth frame `64FC1`", stderr=["{file}", DEPTH, "message", "64FC1"])

    # ---- depth values
    def depth_values(name, fn, exit, pairs, why, stderr=(), **kw):
        def edit(o):
            vals = list(struct.unpack(f"<{len(o.data) // 4}f", bytes(o.data)))
            o.data = struct.pack(f"<{len(vals)}f", *[fn(i, v) for i, v in enumerate(vals)])
        img_case(name, DEPTH, None, edit, exit, pairs, why, stderr=list(stderr), finite_motion=True, **kw)

    nan, inf = math.nan, math.inf
    depth_values("depth_nan_some", lambda i, v: nan if i % 3 == 0 else v, 0, 3,
                 "a third NaN: invalid pixels, motion still finite")
    depth_values("depth_inf_some", lambda i, v: (inf if i % 2 else -inf) if i % 5 == 0 else v, 0, 3,
                 "a fifth +-inf: invalid")
    # Runs of 7 pixels, a quarter of them: "every 4th pixel" would be every 4th column
    # at this width, exactly the refinement's stride-4 sampling grid, and test aliasing
    # instead of negative depth.
    depth_values("depth_negative_some", lambda i, v: -v if (i // 7) % 4 == 0 else v, 0, 3,
                 "a quarter negative: invalid")
    depth_values("depth_nan_all", lambda i, v: nan, "SEE", "SEE", "every depth NaN", stderr=["SEE"])
    depth_values("depth_zero_all", lambda i, v: 0.0, "SEE", "SEE", "every depth 0 (no depth at all)",
                 stderr=["SEE"])
    depth_values("depth_huge_values", lambda i, v: 1e30, "SEE", "SEE", "every depth 1e30 m", stderr=["SEE"])

    # ---- camera info
    msgs = [m for m in load(synth) if m.topic != INFO]
    case("caminfo_missing", msgs, 1, ["{file}", "camera"], None, "no CameraInfo and no --fx: cannot unproject")
    case("caminfo_missing_with_flags", msgs, 0, [], 3, "no CameraInfo, intrinsics on the command line",
         args=PROCESS + ["--fx", "60", "--fy", "60", "--cx", "31.5", "--cy", "23.5"])

    def info_case(name, edit, exit, pairs, why, stderr=("{file}", INFO), **kw):
        msgs = load(synth)
        for m in frames(msgs, INFO):
            edit(m.obj)
        case(name, msgs, exit, list(stderr), pairs, why=why, **kw)

    def set_k(idx, v):
        def f(o):
            k = list(o.k)
            k[idx] = v
            o.k = k
        return f

    info_case("caminfo_fx_zero", set_k(0, 0.0), 1, None, "fx = 0")
    info_case("caminfo_k_nan", set_k(2, nan), 1, None, "cx NaN")
    info_case("caminfo_k_all_zero", lambda o: setattr(o, "k", [0.0] * 9), 1, None,
              "an uncalibrated camera publishes K = 0")
    info_case("caminfo_fy_negative", set_k(4, -60.0), 1, None, "fy < 0")
    info_case("caminfo_size_mismatch", setf(width=640, height=480), "SEE", "SEE",
              "CameraInfo says 640x480, images are 64x48", stderr=["SEE"])

    # ---- streams
    case("color_only", [m for m in load(synth) if m.topic != DEPTH], 1, ["{file}", "depth"], None,
         "colour without depth")
    case("depth_only", [m for m in load(synth) if m.topic != COLOR], 1, ["{file}", "colour"], None,
         "depth without colour")
    msgs = load(synth)
    t = [m.log_time for m in frames(msgs, COLOR)]
    for topic in (COLOR, DEPTH, INFO):
        fs = frames(msgs, topic)
        set_stamp(fs[1], t[2])
        set_stamp(fs[2], t[1])
    case("stamps_nonmonotonic", msgs, "SEE", ["SEE"], "SEE",
         "frames 1 and 2 carry each other's stamps (also in log time, the file is written out of order)")
    msgs = load(synth)
    for topic in (COLOR, DEPTH, INFO):
        set_stamp(frames(msgs, topic)[2], t[1])
    case("stamps_duplicated", msgs, "SEE", ["SEE"], "SEE", "frame 2 has frame 1's stamp")
    msgs = load(synth)
    for m in frames(msgs, DEPTH):
        set_stamp(m, m.log_time + 50_000_000)
    case("stamps_depth_50ms_late", msgs, 1, ["{file}"], None,
         "every depth 50 ms after its colour (> --max-dt-ms 20): no pair")

    def halve_depth(o):
        vals = struct.unpack(f"<{len(o.data) // 4}f", bytes(o.data))
        rows = [vals[r * 64:(r + 1) * 64:2] for r in range(0, 48, 2)]
        o.width, o.height, o.step = 32, 24, 128
        o.data = struct.pack(f"<{32 * 24}f", *[v for row in rows for v in row])

    img_case("color_depth_sizes_differ", DEPTH, None, halve_depth, "SEE", "SEE",
             "every depth 32x24, colour 64x48", stderr=["SEE"])
    img_case("one_depth_other_size", DEPTH, 2, halve_depth, "SEE", "SEE",
             "depth frame 2 is 32x24", stderr=["SEE"])
    msgs = [m for m in load(synth) if m.log_time == t[0]]
    case("single_frame", msgs, "SEE", ["SEE"], "SEE", "one frame: no pair to process")
    case("no_messages", [], "SEE", ["SEE"], None, "a valid MCAP with no messages")

    # ---- ground truth read by --flow gt / --rigidity gt: missing, short, damaged
    every = load(synth, None)
    case("gt_valid", every, 0, [], pairs=3, args=GT_BOTH,
         why="the synth log with its ground truth, read by --flow gt --rigidity gt")
    last = t[-2]  # frame t of the last pair
    case("gt_flow_short", [m for m in every if not (m.topic in (GT_FLOW, GT_FLOW_BACK) and m.log_time == last)],
         3, ["{file}", GT_FLOW], pairs=2, args=GT_BOTH,
         why="no ground-truth flow for the last pair: the pairs before it are kept")
    case("gt_rigidity_short", [m for m in every if not (m.topic == GT_RIGIDITY and m.log_time >= last)],
         3, ["{file}", GT_RIGIDITY], pairs=2, args=GT_BOTH,
         why="no ground-truth rigidity from the last pair's first frame on: the pairs before it are kept")
    case("gt_flow_backward_missing", [m for m in every if m.topic != GT_FLOW_BACK],
         1, ["{file}", GT_FLOW_BACK], None, args=GT_BOTH,
         why="the backward ground-truth flow is missing: refused before any pair")
    case("gt_rigidity_missing", [m for m in every if m.topic != GT_RIGIDITY],
         1, ["{file}", GT_RIGIDITY], None, args=GT_BOTH,
         why="no ground-truth rigidity at all: refused before any pair")

    # ---- the real nav2 log (no images)
    nav = bytearray(nav2.read_bytes())
    nn = len(nav)
    case("nav2_process", nav, 1, ["{file}", "no image topics"], None, "a real log without images")
    case("nav2_trunc_half_inspect", nav[: nn // 2], 3, ["{file}", "data loss", "messages ("], None,
         "inspect of the real log cut in half", args=INSPECT)
    case("nav2_trunc_summary_inspect", nav[: summary_start(nav) + 50], 3, ["{file}", "data loss"], None,
         "real log cut in its summary", args=INSPECT)
    case("nav2_trunc_half_process", nav[: nn // 2], 1, ["{file}"], None, "process of the cut real log")
    for k in range(4):
        b = bytearray(nav)
        at = 8 + (k * 130363 + 4099) % (nn - 16)
        b[at] ^= 0xFF
        case(f"nav2_flip_{k}_inspect", b, "SEE", ["{file}"], None, f"real log, byte {at} flipped", args=INSPECT)

    for c in cases:
        for k, v in JUDGED.get(c["name"], {}).items():
            c[k] = [x.replace("{file}", c["file"]) for x in v] if k in ("stderr", "stdout") else v
        assert "SEE" not in json.dumps([c["exit"], c["stderr"], c["pairs"]]), f"{c['name']}: no expectation"
    (out / "manifest.json").write_text(json.dumps({"cases": cases, "modes": MODES}, indent=1))
    print(f"wrote {len(cases)} cases to {out}")


if __name__ == "__main__":
    main()
