"""Damaged recordings (issue 13, items 8-9): everything intact is salvaged, nothing damaged passes as good.

Every file here is a real ``quasirigid-sim run --mcap`` recording (50 time units, 10 010 messages in four
zstd chunks, or more when the writer's half-second flush falls inside the run on a loaded machine),
damaged byte by byte the way storage damages files; what replay and recover make of it is checked against
the undamaged file read by mcap's own reader (CRCs validated) and by rosbags.
"""

from __future__ import annotations

import random
import re
import struct
import zlib
from io import BytesIO
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from quasirigid_sim.cli import main
from quasirigid_sim.ros.messages import EVENTS, TOPICS
from quasirigid_sim.telemetry.mcap_read import read_run

#: 1001 ticks (t = 0..50 every 0.05), one message on every topic but ~/events each (markers too, at 20 Hz)
MESSAGES = 1001 * sum(t is not EVENTS for t in TOPICS)
pytestmark = pytest.mark.slow     # each test reads and recovers a 10 010-message file, 1.5-4 s

#: a chunk record: opcode, length, start, end, uncompressed size, CRC, then the compression string
_CHUNK_FIXED = 1 + 8 + 8 + 8 + 8 + 4


class Layout(NamedTuple):
    """The undamaged file as mcap's own reader sees it."""

    blob: bytes
    chunks: list          # ChunkIndex records, in file order
    per_chunk: list       # the messages of each chunk, CRC validated
    topics: dict          # channel id → topic
    messages: set         # every message: (topic, sequence, log time, payload)


def _layout(path: Path) -> Layout:
    blob = path.read_bytes()
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    topics = {cid: c.topic for cid, c in summary.channels.items()}
    records = StreamReader(BytesIO(blob), emit_chunks=True, validate_crcs=True).records
    per_chunk = [[r for r in breakup_chunk(c, validate_crc=True) if isinstance(r, Message)]
                 for c in records if isinstance(c, Chunk)]
    everything = {(topics[m.channel_id], m.sequence, m.log_time, m.data) for ms in per_chunk for m in ms}
    return Layout(blob, sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset), per_chunk,
                  topics, everything)


@pytest.fixture(scope="module")
def original(tmp_path_factory) -> tuple[Path, Layout]:
    path = tmp_path_factory.mktemp("damaged") / "run50.mcap"
    assert main(["run", "--t-end", "50", "--dt-out", "0.05", "--mcap", str(path), "--no-progress"]) == 0
    layout = _layout(path)
    assert len(layout.chunks) >= 3 and len(layout.messages) == MESSAGES   # the file (3 chunks unloaded, 4 with ~/temperature)
    return path, layout


def _read_back(path: Path) -> tuple[set, int]:
    """Every message of a file by mcap's indexed reader (CRCs validated), and rosbags' count."""
    from rosbags.highlevel import AnyReader

    with open(path, "rb") as fh:
        got = {(c.topic, m.sequence, m.log_time, m.data)
               for _, c, m in make_reader(fh, validate_crcs=True).iter_messages(log_time_order=False)}
    with AnyReader([path]) as reader:
        count = sum(1 for _ in reader.messages())
    return got, count


def _chunk_spans(layout: Layout) -> list[tuple[int, int]]:
    """Each chunk with its message indexes: [start, end) in the file."""
    starts = [c.chunk_start_offset for c in layout.chunks]
    last = layout.chunks[-1]
    return list(zip(starts, starts[1:] + [last.chunk_start_offset + last.chunk_length + last.message_index_length],
                    strict=True))


def _keys(layout: Layout, k: int) -> set:
    """The messages of chunk ``k`` (from 0) as (topic, sequence, log time, payload)."""
    return {(layout.topics[m.channel_id], m.sequence, m.log_time, m.data) for m in layout.per_chunk[k]}


def _data_offset(chunk) -> int:
    return chunk.chunk_start_offset + _CHUNK_FIXED + 4 + len(chunk.compression) + 8


def _write(tmp_path: Path, name: str, data: bytes | bytearray) -> Path:
    path = tmp_path / f"{name}.mcap"
    path.write_bytes(bytes(data))
    return path


def _span(chunk) -> str:
    return f"{chunk.message_start_time * 1e-9:.3f}–{chunk.message_end_time * 1e-9:.3f} s"


def _run_cli(capsys, *args) -> tuple[int, str]:
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out + out.err


def _replay_and_recover(capsys, tmp_path: Path, bad: Path) -> tuple[int, str, int, str, Path]:
    rc_replay, replayed = _run_cli(capsys, "replay", bad, "--rrd", tmp_path / "out.rrd")
    out = tmp_path / "recovered.mcap"
    rc_recover, recovered = _run_cli(capsys, "recover", bad, out)
    return rc_replay, replayed, rc_recover, recovered, out


def _flip_that_decompresses(blob: bytes, chunk, rng: random.Random, flips: int) -> bytearray:
    """``flips`` flipped bits in ``chunk``'s compressed data that zstd still decompresses (different data):
    the damage a CRC is there to catch."""
    start, size = _data_offset(chunk), chunk.compressed_size
    original = zstandard.decompress(blob[start:start + size], chunk.uncompressed_size)
    for _ in range(5000):
        damaged = bytearray(blob)
        for _ in range(flips):
            damaged[start + rng.randrange(size // 4, size)] ^= 1 << rng.randrange(8)
        try:
            data = zstandard.decompress(bytes(damaged[start:start + size]), chunk.uncompressed_size)
        except zstandard.ZstdError:
            continue
        if data != original:
            return damaged
    raise AssertionError("no flip that still decompresses")


def _ticks_outside(complete, chunks) -> np.ndarray:
    """The ticks of ``complete`` none of whose messages is in ``chunks``."""
    keep = np.ones(len(complete), bool)
    for c in chunks:
        keep &= ~((complete.t >= c.message_start_time * 1e-9 - 1e-9) & (complete.t <= c.message_end_time * 1e-9 + 1e-9))
    return complete.t[keep]


# item 8: chunk CRCs are checked, and the summary's counts are used

def test_a_flipped_bit_that_still_decompresses_is_left_out_named_and_not_laundered(original, tmp_path, capsys):
    path, layout = original
    first, n = layout.chunks[0], len(layout.chunks)
    bad = _write(tmp_path, "bit", _flip_that_decompresses(layout.blob, first, random.Random(8), 1))
    lost = len(layout.per_chunk[0])
    rc_replay, replayed, rc_recover, recovered, out = _replay_and_recover(capsys, tmp_path, bad)
    for rc, text in ((rc_replay, replayed), (rc_recover, recovered)):
        assert rc == 1, text                                  # data had to be dropped
        assert "damaged" in text and "complete" not in text, text
        assert f"salvaged {MESSAGES - lost} of {MESSAGES} messages" in text, text   # the summary's count
        assert re.search(rf"chunk 1 of {n} .*{_span(first)}.*CRC.*{lost} messages lost", text), text
        assert "Traceback" not in text
    # only verified messages are written: each one byte for byte one of the original's
    got, count = _read_back(out)
    assert got <= layout.messages and len(got) == count == MESSAGES - lost
    assert got == layout.messages - _keys(layout, 0)
    # replay: the ticks of the two intact chunks, on their own simulation times (not moved to t = 0)
    complete, _ = read_run(path)
    data, _ = read_run(bad)
    np.testing.assert_array_equal(data.t, _ticks_outside(complete, [first]))
    rows = np.searchsorted(complete.t, data.t)
    np.testing.assert_array_equal(data.quaternion, complete.quaternion[rows])
    np.testing.assert_array_equal(data.energies, complete.energies[rows])


def test_a_damaged_compression_field_is_named_and_the_data_it_verifies_kept(original, tmp_path, capsys):
    path, layout = original
    second = layout.chunks[1]
    damaged = bytearray(layout.blob)
    damaged[second.chunk_start_offset + _CHUNK_FIXED + 4 + 1] ^= 0x20    # "zstd" → "zSTD"-like
    bad = _write(tmp_path, "compression", damaged)
    rc_replay, replayed, rc_recover, recovered, out = _replay_and_recover(capsys, tmp_path, bad)
    for rc, text in ((rc_replay, replayed), (rc_recover, recovered)):
        assert rc == 0, text                                   # nothing dropped: the CRC vouches for it
        assert "damaged" in text and "complete" not in text and "compression" in text, text
        assert f"chunk 2 of {len(layout.chunks)}" in text and f"{MESSAGES} of {MESSAGES}" in text, text
    got, count = _read_back(out)
    assert got == layout.messages and count == MESSAGES
    complete, _ = read_run(path)
    data, _ = read_run(bad)
    np.testing.assert_array_equal(data.t, complete.t)
    np.testing.assert_array_equal(data.moments, complete.moments)


def _duplicated(layout: Layout, k: int = 1) -> bytes:
    """Chunk ``k`` (from 0, with its message indexes) written twice."""
    a, b = _chunk_spans(layout)[k]
    return layout.blob[:b] + layout.blob[a:b] + layout.blob[b:]


def _swapped(layout: Layout, i: int = 0, j: int = 1) -> bytes:
    """Chunks ``i`` < ``j`` (each with its message indexes) in each other's place."""
    (a, b), (c, d) = _chunk_spans(layout)[i], _chunk_spans(layout)[j]
    blob = layout.blob
    return blob[:a] + blob[c:d] + blob[b:c] + blob[a:b] + blob[d:]


def _cut_out(layout: Layout, k: int = 1) -> bytes:
    """Chunk ``k`` (with its message indexes) gone."""
    a, b = _chunk_spans(layout)[k]
    return layout.blob[:a] + layout.blob[b:]


@pytest.mark.parametrize("damage", [_duplicated, _swapped])
def test_duplicated_or_swapped_chunks_read_as_the_one_run_that_was_written(original, tmp_path, capsys, damage):
    path, layout = original
    bad = _write(tmp_path, damage.__name__, damage(layout))
    rc_replay, replayed, rc_recover, recovered, out = _replay_and_recover(capsys, tmp_path, bad)
    for rc, text in ((rc_replay, replayed), (rc_recover, recovered)):
        assert rc == 0, text                                   # nothing lost
        assert "damaged" in text and "complete" not in text and f"{MESSAGES} of {MESSAGES}" in text, text
        assert ("duplicate" if damage is _duplicated else "order") in text, text
    complete, _ = read_run(path)
    data, _ = read_run(bad)
    assert len(data) == 1001 and data.t[-1] == pytest.approx(50.0)       # 50 units, not 61-71
    assert {e.run for e in data.events} <= {0}
    np.testing.assert_array_equal(data.t, complete.t)
    np.testing.assert_array_equal(data.quaternion, complete.quaternion)
    got, count = _read_back(out)
    assert got == layout.messages and count == MESSAGES


def test_a_chunk_cut_out_of_the_file_is_caught_by_the_summarys_counts(original, tmp_path, capsys):
    _, layout = original
    bad = _write(tmp_path, "cut_out", _cut_out(layout))
    lost = len(layout.per_chunk[1])
    rc_replay, replayed, rc_recover, recovered, out = _replay_and_recover(capsys, tmp_path, bad)
    for rc, text in ((rc_replay, replayed), (rc_recover, recovered)):
        assert rc == 1 and "damaged" in text and f"salvaged {MESSAGES - lost} of {MESSAGES}" in text, text
    got, _ = _read_back(out)
    assert got <= layout.messages and len(got) == MESSAGES - lost


# item 9: salvage goes past a bad record

def test_five_flipped_bytes_in_the_first_chunk_lose_that_chunk_only(original, tmp_path, capsys):
    path, layout = original
    first = layout.chunks[0]
    damaged = bytearray(layout.blob)
    rng = random.Random(9)
    for _ in range(5):
        damaged[_data_offset(first) + rng.randrange(first.compressed_size)] ^= 0xFF
    bad = _write(tmp_path, "five", damaged)
    lost = len(layout.per_chunk[0])      # MESSAGES - lost = 5256 in the three chunks
    rc_replay, replayed, rc_recover, recovered, out = _replay_and_recover(capsys, tmp_path, bad)
    for rc, text in ((rc_replay, replayed), (rc_recover, recovered)):
        assert rc == 1 and f"salvaged {MESSAGES - lost} of {MESSAGES} messages" in text, text
        assert re.search(rf"chunk 1 of {len(layout.chunks)} .*{_span(first)}.*{lost} messages lost", text), text
    got, count = _read_back(out)
    assert got == layout.messages - _keys(layout, 0) and count == MESSAGES - lost
    complete, _ = read_run(path)
    data, _ = read_run(bad)
    np.testing.assert_array_equal(data.t, _ticks_outside(complete, [first]))


@pytest.mark.parametrize("summary", [True, False], ids=["chunk index", "no summary"])
def test_a_destroyed_chunk_header_is_skipped_to_the_next_chunk(original, tmp_path, capsys, summary):
    """With the index, salvage jumps to the next chunk it names; without it (a killed writer's file),
    to the next chunk record found by its opcode."""
    _, layout = original
    first, second, third = layout.chunks[:3]
    damaged = bytearray(layout.blob)
    rng = random.Random(91)
    for k in range(48):        # opcode, length, times, sizes, CRC: all garbage
        damaged[second.chunk_start_offset + k] = rng.randrange(256)
    if not summary:            # cut where DataEnd starts: the data section only, as after SIGKILL
        metadata = next(m for m in _metadata_indexes(layout) if m.name == "rosbag2")
        damaged = damaged[:max(_chunk_spans(layout)[-1][1], metadata.offset + metadata.length)]
    bad = _write(tmp_path, "header", damaged)
    lost = len(layout.per_chunk[1])
    rc_replay, replayed, rc_recover, recovered, out = _replay_and_recover(capsys, tmp_path, bad)
    for rc, text in ((rc_replay, replayed), (rc_recover, recovered)):
        assert rc == 1 and "damaged" in text, text
        assert f"salvaged {MESSAGES - lost}" in text, text
        # named by the index, or bounded by its neighbours' times when there is none
        when = _span(second) if summary else f"{first.message_end_time * 1e-9:.3f}–{third.message_start_time * 1e-9:.3f} s"
        assert re.search(rf"{second.chunk_start_offset}.*{when}.*{lost} messages lost", text), text
    got, count = _read_back(out)
    assert got == layout.messages - _keys(layout, 1) and count == MESSAGES - lost


def _metadata_indexes(layout: Layout) -> list:
    with BytesIO(layout.blob) as fh:
        return make_reader(fh).get_summary().metadata_indexes


def _schema_spans(data: bytes) -> list[tuple[int, int, int]]:
    """(start, end, name length) of each Schema record in a chunk's uncompressed records."""
    spans, pos = [], 0
    while pos < len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x03:
            spans.append((pos, pos + 9 + length, struct.unpack_from("<I", data, pos + 11)[0]))
        pos += 9 + length
    return spans


def test_flipped_bytes_in_a_schema_text_lose_only_their_chunk(original, tmp_path, capsys):
    """Three flipped bytes that zstd decompresses into a schema name that is no longer UTF-8 (the
    issue's UnicodeDecodeError: 0 messages, "from a file without its summary")."""
    _, layout = original
    first = layout.chunks[0]
    start, size = _data_offset(first), first.compressed_size
    clean = zstandard.decompress(layout.blob[start:start + size], first.uncompressed_size)
    spans = _schema_spans(clean)
    for at in range(start, start + 5000):
        damaged = bytearray(layout.blob)
        for k in range(3):
            damaged[at + k] ^= 0x20
        try:
            data = zstandard.decompress(bytes(damaged[start:start + size]), first.uncompressed_size)
        except zstandard.ZstdError:
            continue
        changed = np.nonzero(np.frombuffer(data, np.uint8) != np.frombuffer(clean, np.uint8))[0] \
            if len(data) == len(clean) else []
        if len(changed) and all(any(a <= i < b for a, b, _ in spans) for i in changed):
            names = [data[a + 15:a + 15 + n] for a, _, n in spans]
            if any(not _utf8(name) for name in names):
                break
    else:
        raise AssertionError("no flip of the schema text found")
    assert zlib.crc32(data) != zlib.crc32(clean)      # what the chunk's CRC catches
    bad = _write(tmp_path, "schema", damaged)
    lost = len(layout.per_chunk[0])
    rc_replay, replayed, rc_recover, recovered, out = _replay_and_recover(capsys, tmp_path, bad)
    for rc, text in ((rc_replay, replayed), (rc_recover, recovered)):
        assert rc == 1 and f"salvaged {MESSAGES - lost} of {MESSAGES}" in text, text
        assert "without its summary" not in text and "UnicodeDecodeError" not in text, text
    got, count = _read_back(out)
    assert len(got) == count == MESSAGES - lost and got <= layout.messages


def _utf8(raw: bytes) -> bool:
    try:
        raw.decode()
    except UnicodeDecodeError:
        return False
    return True


def test_recover_writes_no_file_when_no_message_is_intact(tmp_path, capsys):
    path = tmp_path / "short.mcap"
    assert main(["run", "--t-end", "2", "--dt-out", "0.05", "--mcap", str(path), "--no-progress"]) == 0
    layout = _layout(path)
    assert len(layout.chunks) == 1
    bad = _write(tmp_path, "none", _flip_that_decompresses(layout.blob, layout.chunks[0], random.Random(3), 1))
    capsys.readouterr()
    rc, text = _run_cli(capsys, "recover", bad, tmp_path / "out.mcap")
    assert rc == 2 and not (tmp_path / "out.mcap").exists(), text
    lines = text.strip().splitlines()
    assert len(lines) == 1 and "'mcap'" in lines[0] and "CRC" in lines[0] and "chunk 1 of 1" in lines[0], text


# what held (issue 13): damaged files never traceback or hang; now also: never pass off damage as good

def _fuzzed(layout: Layout, rng: random.Random) -> list[tuple[str, bytes, bool]]:
    """(name, damaged bytes, is it a truncation) for every kind of damage, seeded."""
    blob, n = layout.blob, len(layout.blob)
    spans = _chunk_spans(layout)
    cuts = [9, 60, spans[0][0] + 1, spans[1][0], spans[1][0] + 100, spans[2][1] - 1, n - 37, n - 1]
    cuts += sorted(rng.randrange(8, n) for _ in range(6))
    out = [(f"cut at {c}", blob[:c], True) for c in cuts]                        # 14 truncations
    out.append(("zeroed footer", blob[:-37] + bytes(29) + blob[-8:], False))
    out.append(("random bytes", blob[:8] + rng.randbytes(n - 8), False))
    for size in (1, 16, 256, 4096):
        at = rng.randrange(8, n - size)
        out.append((f"{size} random bytes at {at}", blob[:at] + rng.randbytes(size) + blob[at + size:], False))
    for flips in (1, 1, 2, 3, 5, 8, 20, 50, 200):
        damaged = bytearray(blob)
        for _ in range(flips):
            damaged[rng.randrange(8, n)] ^= 1 << rng.randrange(8)
        out.append((f"{flips} bit flips", bytes(damaged), False))
    for at in [spans[k][0] + rng.randrange(48) for k in range(3)] + [rng.randrange(len(blob) - 400, len(blob))]:
        damaged = bytearray(blob)   # a chunk's header fields; the summary
        damaged[at] ^= 1 << rng.randrange(8)
        out.append((f"a bit flip at {at}", bytes(damaged), False))
    for k in range(3):
        out.append((f"chunk {k + 1} twice", _duplicated(layout, k), False))
        out.append((f"chunk {k + 1} cut out", _cut_out(layout, k), False))
    for i, j in ((0, 1), (1, 2), (0, 2)):
        out.append((f"chunks {i + 1} and {j + 1} swapped", _swapped(layout, i, j), False))
    for _ in range(2):
        at = rng.randrange(8, n)
        out.append((f"a byte inserted at {at}", blob[:at] + rng.randbytes(1) + blob[at:], False))
        out.append((f"a byte removed at {at}", blob[:at] + blob[at + 1:], False))
    return out


def test_fuzzed_damage_never_tracebacks_hangs_or_passes_off_damage_as_good(original, tmp_path, capsys):
    import signal

    _, layout = original
    blob = layout.blob
    summary_start = struct.unpack_from("<Q", blob, len(blob) - 8 - 20)[0]    # the footer's
    spans = _chunk_spans(layout)
    metadata = [(m.offset, m.offset + m.length) for m in _metadata_indexes(layout)]
    variants = _fuzzed(layout, random.Random(20261213))
    assert len(variants) >= 44

    def hung(*_):
        raise TimeoutError("no answer in 120 s")

    previous = signal.signal(signal.SIGALRM, hung)
    outcomes = []
    try:
        for k, (name, damaged, truncated) in enumerate(variants):
            bad = _write(tmp_path, f"fuzz{k}", damaged)
            out = tmp_path / f"fuzz{k}.recovered.mcap"
            signal.alarm(120)
            try:
                rc_replay, replayed = _run_cli(capsys, "replay", bad, "--rrd", tmp_path / f"fuzz{k}.rrd")
                rc_recover, recovered = _run_cli(capsys, "recover", bad, out)
            finally:
                signal.alarm(0)
            outcomes.append((name, rc_replay, rc_recover))
            for rc, text in ((rc_replay, replayed), (rc_recover, recovered)):
                assert rc in (0, 1, 2) and "Traceback" not in text, (name, text)
                assert rc != 2 or len(text.strip().splitlines()) == 1, (name, text)
            if rc_recover == 2:
                assert not out.exists(), name
                continue
            got, count = _read_back(out)
            assert got <= layout.messages, name                       # nothing altered is written
            assert count == len(got) == int(re.search(r"wrote .*: (\d+) ", recovered).group(1)), (name, recovered)
            # every chunk whose bytes survived is salvaged, when its channels are defined somewhere intact
            defined = blob[spans[0][0]:spans[0][1]] in damaged or damaged.endswith(blob[summary_start - 13:])
            for (a, b), messages in zip(spans, layout.per_chunk, strict=True):
                if defined and blob[a:b] in damaged:
                    assert {(layout.topics[m.channel_id], m.sequence, m.log_time, m.data) for m in messages} <= got, \
                        (name, recovered)
            if rc_recover == 0 and not truncated:
                assert got == layout.messages, (name, recovered)     # exit 0: nothing was lost
            if "complete file" in replayed + recovered:   # only where MCAP has no check: metadata values
                assert got == layout.messages and _differs_only_in(damaged, blob, metadata), (name, recovered)
    finally:
        signal.signal(signal.SIGALRM, previous)
    print("\n".join(f"{name}: replay {a}, recover {b}" for name, a, b in outcomes))
    assert {rc for _, _, rc in outcomes} >= {0, 1, 2}     # the fuzz reaches every outcome


def _differs_only_in(damaged: bytes, blob: bytes, spans: list[tuple[int, int]]) -> bool:
    """Whether ``damaged`` is ``blob`` but for bytes inside ``spans`` (records MCAP gives no CRC; this
    project's writers leave the data section's CRC at 0)."""
    if len(damaged) != len(blob):
        return False
    changed = np.nonzero(np.frombuffer(damaged, np.uint8) != np.frombuffer(blob, np.uint8))[0]
    return all(any(a <= i < b for a, b in spans) for i in changed)
