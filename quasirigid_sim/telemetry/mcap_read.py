"""Reading recordings back: complete files, files cut short by a crash, damaged files, and recovery.

:class:`McapScan` reads an MCAP file record by record and keeps only what it
can verify: a chunk whose CRC fails is left out (and named, with its time
range and the messages it held), salvage goes on past an unreadable record
(to the next chunk the index names, or the next chunk record found by its
opcode), messages read twice are dropped and chunks out of order are read in
the order they were written; the summary's counts say what is missing. A file
without its summary (a SIGKILLed writer) is read up to its last complete
record. :func:`read_run` turns a recording of the node's topics into
:class:`RunData`, keeping the runs between ``~/reset`` calls apart;
:func:`recover` writes the verified messages into a complete file (summary,
statistics, chunk indexes, and rosbag2's metadata record for what it holds),
as ``mcap recover`` / ``ros2 bag reindex`` would.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import mmap
import re
import struct
import zlib
from collections.abc import Iterator
from functools import cmp_to_key
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap import records
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode

from ..core.analysis import EventKind
from ..core.parameters import ParameterError, mass_of_box
from ..ros import messages
from .records import PARAMETERS_METADATA, BagTopic, RecordedEvent, RunData

#: the node's topics a run is read back from (relative names, from the topic table)
READ_TOPICS = tuple(t.name for t in (messages.POSE, messages.PRINCIPAL_MOMENTS, messages.INERTIA,
                                     messages.ENERGY, messages.TEMPERATURE, messages.EVENTS, messages.MARKERS))
ARRAY_TOPICS = (messages.PRINCIPAL_MOMENTS.name, messages.INERTIA.name, messages.ENERGY.name,
                messages.TEMPERATURE.name)

NOT_MCAP = "an MCAP file (ROS 2 profile, CDR messages)"
MAGIC = b"\x89MCAP0\r\n"
#: compressions MCAP defines for chunks; a damaged compression field is tried against each
COMPRESSIONS = ("zstd", "lz4", "")
#: the most a chunk may claim to decompress to (mcap's own record size limit)
MAX_CHUNK = 4 * 2**30
_CHUNK_FIELDS = struct.Struct("<QQQII")      # start, end, uncompressed size, CRC, compression length
_MESSAGE_FIELDS = struct.Struct("<HIQQ")     # channel, sequence, log time, publish time
_RECORD_HEADER = struct.Struct("<BQ")        # opcode, length
_INDEX_ENTRY = struct.Struct("<QQ")          # a message index entry: log time, offset in the chunk
#: records that may end the data section's records, and that salvage resynchronises on
_RESYNC = re.compile(b"[%s]" % bytes([Opcode.CHUNK, Opcode.METADATA, Opcode.DATA_END]))
_SUMMARY_OPCODES = {Opcode.SCHEMA, Opcode.CHANNEL, Opcode.STATISTICS, Opcode.CHUNK_INDEX,
                    Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET}


class _Unreadable(Exception):
    """A record that does not parse or verify (the message says why); ``past_end``: it runs past the end of
    the file, as the last record of a file cut short does."""

    def __init__(self, why: str, past_end: bool = False) -> None:
        super().__init__(why)
        self.past_end = past_end


class _ExactStream(ReadDataStream):
    """mcap's record parsers on one record's bytes, refusing a field that runs past the record."""

    def read(self, length: int) -> bytes:
        data = super().read(length)
        if len(data) != length:
            raise _Unreadable("a field runs past the record's end")
        return data


def _record(buf: Any, pos: int, end: int) -> tuple[int, int, int]:
    """(opcode, start, end of the body) of the record at ``pos``."""
    if end - pos < 9:
        raise _Unreadable("an incomplete record header", past_end=True)
    opcode, length = struct.unpack_from("<BQ", buf, pos)
    if length > end - pos - 9:
        raise _Unreadable(f"a record (opcode 0x{opcode:02x}) whose length runs past the end of the file",
                          past_end=True)
    return opcode, pos + 9, pos + 9 + length


def _parse(opcode: int, body: bytes) -> Any:
    """The record ``body`` by mcap's own parser, which must fill it exactly."""
    kinds = {Opcode.HEADER: records.Header, Opcode.FOOTER: records.Footer, Opcode.SCHEMA: records.Schema,
             Opcode.CHANNEL: records.Channel, Opcode.MESSAGE_INDEX: records.MessageIndex,
             Opcode.CHUNK_INDEX: records.ChunkIndex, Opcode.STATISTICS: records.Statistics,
             Opcode.METADATA: records.Metadata, Opcode.METADATA_INDEX: records.MetadataIndex,
             Opcode.ATTACHMENT_INDEX: records.AttachmentIndex, Opcode.SUMMARY_OFFSET: records.SummaryOffset,
             Opcode.DATA_END: records.DataEnd, Opcode.ATTACHMENT: records.Attachment}
    stream = _ExactStream(BytesIO(body))
    try:
        record = kinds[opcode].read(stream)
    except _Unreadable:
        raise
    except Exception as err:   # struct, UTF-8, end of data: the bytes are not this record
        raise _Unreadable(f"a {Opcode(opcode).name.lower()} record that does not parse "
                          f"({type(err).__name__})") from None
    if stream.count != len(body):
        raise _Unreadable(f"a {Opcode(opcode).name.lower()} record whose fields do not fill its length")
    return record


def _message_fields(body: bytes | memoryview) -> tuple[int, int, int, int]:
    """(channel, sequence, log time, publish time) of a message record."""
    if len(body) < _MESSAGE_FIELDS.size:
        raise _Unreadable("a message record shorter than its fields")
    return _MESSAGE_FIELDS.unpack_from(body)


def _message(body: bytes | memoryview) -> records.Message:
    channel_id, sequence, log_time, publish_time = _message_fields(body)
    return records.Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                           publish_time=publish_time, data=bytes(body[_MESSAGE_FIELDS.size:]))


@dataclasses.dataclass
class _Chunk:
    """A chunk record's header, where its data is, and what it verified as."""

    offset: int
    end: int                     # of the record, from its fields (its length field may be damaged)
    start_time: int
    end_time: int
    uncompressed_size: int
    crc: int
    compression: str
    data: tuple[int, int]        # its compressed data: [start, end) in the file
    length_ok: bool              # its length field agrees with its fields


def _chunk_header(buf: Any, pos: int, end: int) -> _Chunk:
    """The chunk record at ``pos``, read from its own fields (its length field is only checked)."""
    fixed = pos + 9 + _CHUNK_FIELDS.size
    if end - pos < 9 + _CHUNK_FIELDS.size:
        raise _Unreadable("an incomplete chunk record", past_end=True)
    length = struct.unpack_from("<Q", buf, pos + 1)[0]
    start_time, end_time, size, crc, name_length = _CHUNK_FIELDS.unpack_from(buf, pos + 9)
    if name_length > 16:
        raise _Unreadable("a chunk record whose compression field is unreadable")
    if end - fixed < name_length + 8:
        raise _Unreadable("an incomplete chunk record", past_end=True)
    name = bytes(buf[fixed:fixed + name_length]).decode("utf-8", "replace")
    data_length = struct.unpack_from("<Q", buf, fixed + name_length)[0]
    data_start = fixed + name_length + 8
    if data_length > end - data_start:
        raise _Unreadable("a chunk record whose data runs past the end of the file", past_end=True)
    record_end = data_start + data_length
    return _Chunk(pos, record_end, start_time, end_time, size, crc, name, (data_start, record_end),
                  length == record_end - pos - 9)


def _decompress(compression: str, raw: bytes, size: int) -> bytes:
    if compression == "zstd":
        claimed = zstandard.frame_content_size(raw)
        if claimed > MAX_CHUNK:
            raise _Unreadable("a zstd frame claiming more than 4 GiB")
        return zstandard.ZstdDecompressor().decompress(raw, max_output_size=min(max(size, 1), MAX_CHUNK))
    if compression == "lz4":
        import lz4.frame

        if (lz4.frame.get_frame_info(raw).get("content_size") or 0) > MAX_CHUNK:
            raise _Unreadable("an lz4 frame claiming more than 4 GiB")
        return lz4.frame.decompress(raw)
    if compression == "":
        return raw
    raise _Unreadable(f"unknown compression {compression!r}")


def _unpack(buf: Any, chunk: _Chunk, compression: str | None = None) -> tuple[bytes, str]:
    """The chunk's records as written, and the compression that gave them: the one its field names, or
    (the field damaged) the one whose output matches its CRC. A chunk without a CRC is taken as it reads."""
    raw = bytes(buf[chunk.data[0]:chunk.data[1]])
    tried = [compression] if compression is not None else list(dict.fromkeys([chunk.compression, *COMPRESSIONS]))
    if chunk.crc == 0:
        tried = tried[:1]
    why = "its data does not decompress"
    for name in tried:
        try:
            data = _decompress(name, raw, chunk.uncompressed_size)
        except Exception as err:   # zstd/lz4 errors, memory: this compression does not give the data
            why = f"its data does not decompress ({type(err).__name__})" if name == chunk.compression else why
            continue
        if chunk.crc == 0 or zlib.crc32(data) == chunk.crc:
            return data, name
        if name == chunk.compression:
            why = "CRC mismatch"
    raise _Unreadable(why)


@dataclasses.dataclass
class _Block:
    """Messages read together: one verified chunk, or a run of messages outside chunks; in file order."""

    offset: int
    end: int
    chunk: _Chunk | None = None
    compression: str = ""
    first_sequence: dict[int, int] = dataclasses.field(default_factory=dict)   # channel → its lowest here
    last_sequence: dict[int, int] = dataclasses.field(default_factory=dict)    # channel → its highest here
    index_crc: dict[int, int] = dataclasses.field(default_factory=dict)   # channel → CRC of its message index
    messages: int = 0
    start_time: int | None = None
    end_time: int | None = None

    def take(self, channel_id: int, sequence: int, log_time: int) -> None:
        """Count one message outside chunks."""
        self.first_sequence[channel_id] = min(self.first_sequence.get(channel_id, sequence), sequence)
        self.last_sequence[channel_id] = max(self.last_sequence.get(channel_id, sequence), sequence)
        self.messages += 1
        self.start_time = log_time if self.start_time is None else min(self.start_time, log_time)
        self.end_time = log_time if self.end_time is None else max(self.end_time, log_time)

    def indexes(self, channel_id: int, crc: int) -> bool:
        """Whether a message index record (its channel, the CRC of its entries) indexes this chunk."""
        return self.index_crc.get(channel_id) == crc


def _message_index(body: bytes) -> tuple[int, int, int]:
    """(channel, entries, CRC of the entries) of a message index record, checked against its layout."""
    if len(body) < 6:
        raise _Unreadable("a message index record shorter than its fields")
    channel_id, length = struct.unpack_from("<HI", body)
    if length != len(body) - 6 or length % 16:
        raise _Unreadable("a message index record whose entries do not fill it")
    return channel_id, length // 16, zlib.crc32(body[6:])


def _overlapping(blocks: list[_Block]) -> set[int]:
    """Ids of the blocks whose sequence numbers on some channel overlap another block's: only their
    messages can be duplicates (all of them, for writers that number every message 0)."""
    out: set[int] = set()
    channels = {c for b in blocks for c in b.first_sequence}
    for channel in channels:
        having = sorted((b for b in blocks if channel in b.first_sequence), key=lambda b: b.first_sequence[channel])
        reach: _Block | None = None    # the block reaching highest so far
        for block in having:
            if reach is not None and block.first_sequence[channel] <= reach.last_sequence[channel]:
                out |= {id(block), id(reach)}
            if reach is None or block.last_sequence[channel] > reach.last_sequence[channel]:
                reach = block
    return out


def _write_order(a: _Block, b: _Block) -> int:
    """Which block the writer wrote first: sequence numbers rise per channel; file order where they say
    nothing (writers that number every message 0)."""
    for channel in sorted(a.first_sequence.keys() & b.first_sequence.keys()):
        if a.first_sequence[channel] != b.first_sequence[channel]:
            return -1 if a.first_sequence[channel] < b.first_sequence[channel] else 1
    return -1 if a.offset < b.offset else 1


@dataclasses.dataclass
class _Summary:
    """A summary section that verified (its records and the footer's CRC)."""

    start: int
    schemas: dict[int, Any]
    channels: dict[int, Any]
    statistics: Any
    chunk_indexes: list[Any]
    metadata_indexes: list[Any]


def _summary_at(buf: Any, start: int, end: int) -> _Summary:
    """The summary section that starts at ``start`` and the footer after it, verified by its CRC."""
    found = _Summary(start, {}, {}, None, [], [])
    pos = start
    while True:
        opcode, body, stop = _record(buf, pos, end)
        if opcode == Opcode.FOOTER:
            footer = _parse(opcode, bytes(buf[body:stop]))
            if bytes(buf[stop:stop + 8]) != MAGIC or stop + 8 != end:
                raise _Unreadable("the footer is not followed by the closing magic")
            if footer.summary_crc and _crc(buf, start, stop - 4) != footer.summary_crc:
                raise _Unreadable("the summary fails its CRC")
            return found
        if opcode not in _SUMMARY_OPCODES:
            raise _Unreadable(f"a record (opcode 0x{opcode:02x}) that has no place in a summary")
        record = _parse(opcode, bytes(buf[body:stop]))
        if opcode == Opcode.SCHEMA:
            found.schemas[record.id] = record
        elif opcode == Opcode.CHANNEL:
            found.channels[record.id] = record
        elif opcode == Opcode.STATISTICS:
            found.statistics = record
        elif opcode == Opcode.CHUNK_INDEX:
            found.chunk_indexes.append(record)
        elif opcode == Opcode.METADATA_INDEX:
            found.metadata_indexes.append(record)
        pos = stop


def _footer_summary_start(buf: Any, end: int) -> int | None:
    """Where the footer says the summary starts (None: no footer there)."""
    footer_at = end - 8 - 29
    if footer_at < 8 or bytes(buf[end - 8:end]) != MAGIC or buf[footer_at] != Opcode.FOOTER:
        return None
    return struct.unpack_from("<Q", buf, footer_at + 9)[0]


def _summary_by_footer(buf: Any, end: int) -> _Summary | str | None:
    """The summary where the footer says it is; why not (text), or None if the file has no footer."""
    footer_at = end - 8 - 29
    if footer_at < 8 or bytes(buf[end - 8:end]) != MAGIC or buf[footer_at] != Opcode.FOOTER:
        return None
    try:
        footer = _parse(Opcode.FOOTER, bytes(buf[footer_at + 9:footer_at + 29]))
        if not footer.summary_start:
            return None
        if not 8 < footer.summary_start <= footer_at:
            raise _Unreadable("the footer points outside the file")
        return _summary_at(buf, footer.summary_start, end)
    except _Unreadable as err:
        return str(err)


def _crc(buf: Any, start: int, stop: int, step: int = 1 << 24) -> int:
    """CRC-32 of ``buf[start:stop]``, 16 MiB at a time (a data section may be larger than memory)."""
    crc = 0
    for at in range(start, stop, step):
        crc = zlib.crc32(buf[at:min(at + step, stop)], crc)
    return crc


def _seconds(ns: int | None) -> str:
    return "-" if ns is None else f"{ns * 1e-9:.3f}"


def _count_message_indexes(buf: Any, start: int, stop: int, verified: list[_Block]) -> int | None:
    """Messages counted by the message index records in ``buf[start:stop]``, found by their exact layout,
    but for those of ``verified`` blocks (None if there is none): what a chunk that could not be read held."""
    count, found, pos = 0, False, start
    while True:
        pos = buf.find(bytes([Opcode.MESSAGE_INDEX]), pos, stop)
        if pos < 0:
            return count if found else None
        try:
            opcode, body, end = _record(buf, pos, stop)
            channel_id, entries, crc = _message_index(bytes(buf[body:end]))
            if not any(block.indexes(channel_id, crc) for block in verified):
                count += entries
                found = True
            pos = end
        except _Unreadable:
            pos += 1


@dataclasses.dataclass
class _Loss:
    """Bytes salvage could not use: a chunk left out, or a stretch it had to skip."""

    offset: int
    end: int
    why: str
    how: str = ""                   # where salvage went on after a stretch ("" for a chunk left out)
    ordinal: int | None = None      # a chunk left out: its place among the chunk records read
    start_time: int | None = None
    end_time: int | None = None
    messages: int | None = None     # what it held, as its message indexes count it
    tail: str = ""                  # a chunk left out: why the records after it (to ``end``) did not read


class McapScan:
    """Every verified message of an MCAP file, in the order written, and what could not be verified.

    After :meth:`iter_messages` has run: ``messages`` (yielded), ``complete``
    (summary and footer verified, nothing damaged), ``cut_off`` (the byte where
    a file cut short stops), ``damage`` (what is not as written, one line
    each), ``lost`` (messages were left out) and ``expected`` (the summary's
    message count, when it has one).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.header: Any = None
        self.schemas: dict[int, Any] = {}
        self.channels: dict[int, Any] = {}
        self.metadata: list[Any] = []
        self.messages = 0
        self.last_log_time: int | None = None
        self.complete = False
        self.cut_off: int | None = None
        self.damage: list[str] = []
        self.lost = False
        self.expected: int | None = None
        self._lost_known = 0                  # messages known lost (``expected`` may say more)
        self._lost_unknown = False            # something was lost that nothing counts
        self._blocks: list[_Block] = []
        self._losses: list[_Loss] = []
        self._notes: list[str] = []
        self._chunk_notes: list[tuple[int, int, str]] = []   # (offset, ordinal, what)
        self._summary: _Summary | None = None
        self._index_trusted = False           # the summary's offsets are this file's
        self._chunks_read = 0
        self._unchecked = 0                   # chunks the writer gave no CRC
        self._last_left_out: _Loss | None = None   # a chunk left out, whose message indexes follow it
        self._data_end = False
        self._footer_problem: str | None = None
        self._footer_points_to: int | None = None   # the summary's start, as the footer says
        self._metadata_at: dict[int, tuple[str, int]] = {}   # offset → (name, record length)
        self._undefined = 0                   # verified messages of channels no verified record defines
        self._indexed: _Block | None = None   # the verified chunk whose message indexes follow
        self._bad_indexes: list[int] = []     # where message index records do not index their chunk
        self._data_crc_failed = False
        self._repeats: list[tuple[_Block, int]] = []

    # -- reading

    def iter_messages(self) -> Iterator[tuple[Any, Any, Any]]:
        """(schema or None, channel, message) of every verified message, in the order written."""
        with self._open() as buf:
            self._read_structure(buf)
            yield from self._verified_messages(buf)
            self._settle(buf)

    def _open(self) -> Any:
        try:
            fh = open(self.path, "rb")
        except OSError as err:
            raise ParameterError("mcap", str(self.path), f"a readable file ({err.strerror})") from None
        with fh:
            try:
                return mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
            except ValueError:   # an empty file
                raise ParameterError("mcap", str(self.path), NOT_MCAP) from None
            except OSError:      # not mappable: read it
                return contextlib.nullcontext(fh.read())

    def _read_structure(self, buf: Any) -> None:
        """The first pass: every record checked, verified chunks noted, damage worked around."""
        end = len(buf)
        if end < 8 + 9 or bytes(buf[:8]) != MAGIC:
            raise ParameterError("mcap", str(self.path), NOT_MCAP)
        by_footer = _summary_by_footer(buf, end)
        self._footer_points_to = _footer_summary_start(buf, end)
        if isinstance(by_footer, _Summary):
            self._summary, self._index_trusted = by_footer, True
        elif by_footer is not None:
            self._footer_problem = f"the summary the footer points to is unusable ({by_footer})"
        pos: int | None = 8
        while pos is not None and pos < end:
            try:
                pos = self._take(buf, pos, end)
            except _Unreadable as err:
                pos = self._get_past(buf, pos, end, err)
        if not self._data_end and self.cut_off is None:
            self.cut_off = end    # cut at a record boundary
        if self._footer_problem:
            self._notes.insert(0, self._footer_problem)
        if self._summary is not None:
            for sid, schema in self._summary.schemas.items():
                self.schemas.setdefault(sid, schema)
            for cid, channel in self._summary.channels.items():
                self.channels.setdefault(cid, channel)
            if self._summary.statistics is not None:
                self.expected = self._summary.statistics.message_count

    def _take(self, buf: Any, pos: int, end: int) -> int | None:
        """Read the record at ``pos``; where the next one starts (None: the data section is over)."""
        if buf[pos] == Opcode.CHUNK:
            return self._take_chunk(buf, pos, end)
        opcode, body, stop = _record(buf, pos, end)
        if opcode == Opcode.MESSAGE:   # a message outside chunks: runs of them are read as one block
            if stop - body < _MESSAGE_FIELDS.size:
                raise _Unreadable("a message record shorter than its fields")
            fields = _MESSAGE_FIELDS.unpack_from(buf, body)
            last = self._blocks[-1] if self._blocks else None
            if last is None or last.chunk is not None or last.end != pos:
                last = _Block(pos, stop)
                self._blocks.append(last)
            last.take(*fields[:3])
            last.end = stop
            return stop
        if opcode >= 0x80:         # a private record: skipped, as the format says, unless it is a chunk
            if _verifies(buf, pos, end, as_chunk=True):   # whose opcode was damaged
                return self._take_chunk(buf, pos, end)
            self._notes.append(f"a record with the private opcode 0x{opcode:02x} ({stop - pos} bytes at byte "
                               f"{pos}) skipped: this project's writers write none")
            return stop
        if opcode == Opcode.MESSAGE_INDEX:
            self._take_message_index(_message_index(bytes(buf[body:stop])), pos)
            return stop
        if opcode not in (Opcode.HEADER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.ATTACHMENT,
                          Opcode.DATA_END):
            raise _Unreadable(f"a record with opcode 0x{opcode:02x}, which has no place in the data section")
        self._indexed = None
        record = _parse(opcode, bytes(buf[body:stop]))
        if opcode == Opcode.DATA_END:
            self._last_left_out = None
            if record.data_section_crc and _crc(buf, 0, pos) != record.data_section_crc:
                self._data_crc_failed = True
            return self._end_of_data(buf, stop, end)
        if opcode == Opcode.HEADER:
            if pos != 8:
                raise _Unreadable("a second header record")
            self.header = record
        elif opcode == Opcode.SCHEMA:
            self.schemas.setdefault(record.id, record)
        elif opcode == Opcode.CHANNEL:
            self.channels.setdefault(record.id, record)
        elif opcode == Opcode.METADATA:
            self.metadata.append(record)
            self._metadata_at[pos] = (record.name, stop - pos)
        return stop

    def _take_message_index(self, index: tuple[int, int, int], pos: int) -> None:
        """A message index record: it counts a chunk left out, or must index the verified chunk it follows
        exactly (it carries no CRC; other readers seek by it)."""
        channel_id, entries, crc = index
        if self._last_left_out is not None:
            self._last_left_out.messages = (self._last_left_out.messages or 0) + entries
        elif self._indexed is None or not self._indexed.indexes(channel_id, crc):
            self._bad_indexes.append(pos)

    def _take_chunk(self, buf: Any, pos: int, end: int) -> int:
        chunk = _chunk_header(buf, pos, end)
        self._chunks_read += 1
        if buf[pos] != Opcode.CHUNK:
            self._chunk_notes.append((pos, self._chunks_read, f"its opcode is damaged (0x{buf[pos]:02x}); its data "
                                      "verified by its CRC and is kept"))
        try:
            data, compression = _unpack(buf, chunk)
            block = self._chunk_block(chunk, data, compression)
        except _Unreadable as err:
            if not chunk.length_ok:
                raise    # where it ends is in doubt too: find the next record
            self._last_left_out = _Loss(pos, chunk.end, str(err), ordinal=self._chunks_read,
                                        start_time=chunk.start_time, end_time=chunk.end_time)
            self._losses.append(self._last_left_out)
            return chunk.end
        self._last_left_out = None
        self._blocks.append(block)
        self._indexed = block
        self._unchecked += chunk.crc == 0
        if compression != chunk.compression:
            self._chunk_notes.append((pos, self._chunks_read, (
                f"its compression field is damaged ({chunk.compression!r}); its data verified as "
                f"{compression or 'uncompressed'} by its CRC and is kept")))
        if not chunk.length_ok:
            self._chunk_notes.append((pos, self._chunks_read,
                                      "its length field is damaged; its data verified by its CRC and is kept"))
        return chunk.end

    def _chunk_block(self, chunk: _Chunk, data: bytes, compression: str) -> _Block:
        """A verified chunk's messages (channels, sequence numbers, times, their index) and definitions."""
        block = _Block(chunk.offset, chunk.end, chunk, compression)
        definitions: dict[int, dict[int, Any]] = {Opcode.SCHEMA: {}, Opcode.CHANNEL: {}}
        first, last, index = block.first_sequence, block.last_sequence, {}
        times = []
        pos, size = 0, len(data)
        while pos < size:   # one loop, no generator: this runs once per message of the file
            opcode, length = _RECORD_HEADER.unpack_from(data, pos)
            start, stop = pos + 9, pos + 9 + length
            if stop > size:
                raise _Unreadable("a record that runs past its chunk's end")
            if opcode == Opcode.MESSAGE:
                if length < _MESSAGE_FIELDS.size:
                    raise _Unreadable("a message record shorter than its fields")
                channel_id, sequence, log_time, _ = _MESSAGE_FIELDS.unpack_from(data, start)
                if channel_id in index:
                    index[channel_id] += _INDEX_ENTRY.pack(log_time, pos)
                    first[channel_id] = min(first[channel_id], sequence)
                    last[channel_id] = max(last[channel_id], sequence)
                else:
                    index[channel_id] = bytearray(_INDEX_ENTRY.pack(log_time, pos))
                    first[channel_id] = last[channel_id] = sequence
                times.append(log_time)
            elif opcode in definitions:
                record = _parse(opcode, data[start:stop])
                definitions[opcode][record.id] = record
            pos = stop
        block.index_crc = {c: zlib.crc32(entries) for c, entries in index.items()}
        block.messages = len(times)
        block.start_time, block.end_time = (min(times), max(times)) if times else (None, None)
        for sid, schema in definitions[Opcode.SCHEMA].items():
            self.schemas.setdefault(sid, schema)
        for cid, channel in definitions[Opcode.CHANNEL].items():
            self.channels.setdefault(cid, channel)
        return block

    def _get_past(self, buf: Any, pos: int, end: int, why: _Unreadable) -> int | None:
        """Past an unreadable record: to the next record that verifies, found by the summary's index
        if it has one, else by its opcode; None if there is none (the file is cut off at ``pos``)."""
        if buf[pos] != Opcode.CHUNK and _verifies(buf, pos, end, as_chunk=True):
            return self._take_chunk(buf, pos, end)     # a chunk whose opcode was damaged
        target, how = self._next_record(buf, pos, end)
        left_out, self._last_left_out = self._last_left_out, None
        if target is not None and left_out is not None and left_out.end == pos:
            left_out.end, left_out.tail = target, why.args[0]    # its message indexes are in there
            return target
        if target is not None:
            self._losses.append(_Loss(pos, target, why.args[0], how))
            return target
        if self._index_trusted:        # the footer is there: nothing is cut off, the rest is unreadable
            self._losses.append(_Loss(pos, self._summary.start, why.args[0], "the summary: nothing before it reads"))
            self._data_end = True
        elif why.past_end:
            self.cut_off = pos         # a file cut short ends in an incomplete record
        else:
            self._losses.append(_Loss(pos, end, why.args[0], "the end of the file: nothing after it reads"))
            self._data_end = True
        return None

    def _next_record(self, buf: Any, pos: int, end: int) -> tuple[int | None, str]:
        if self._index_trusted:
            summary = self._summary
            targets = {c.chunk_start_offset for c in summary.chunk_indexes}
            targets |= {m.offset for m in summary.metadata_indexes} | {summary.start - 13}
            for target in sorted(t for t in targets if t > pos):
                if _verifies(buf, target, end):
                    return target, "the next record the chunk index names"
        for found in _RESYNC.finditer(buf, pos + 1):
            if _verifies(buf, found.start(), end):
                return found.start(), "the next record found by its opcode"
        return None, ""

    def _end_of_data(self, buf: Any, start: int, end: int) -> None:
        """The data section ends at ``start``: the summary and footer after it."""
        self._data_end = True
        if self._index_trusted and self._summary.start == start:
            return None
        try:
            found = _summary_at(buf, start, end)
        except _Unreadable as err:
            if bytes(buf[end - 8:end]) != MAGIC:
                self.cut_off = start    # cut in the summary: every message is before it
            elif start == self._footer_points_to:
                self._footer_problem = f"the summary is unreadable ({err}): its counts and index are not used"
            else:
                self._notes.append(f"the summary is unreadable ({err}): its counts and index are not used")
            return None
        if self._summary is None:
            self._summary = found       # its counts and definitions; not its offsets
            self._footer_problem = (f"the summary is at byte {start}, not where the footer points: the data "
                                    "section changed length, so the index's offsets are not used")
        return None

    def _verified_messages(self, buf: Any) -> Iterator[tuple[Any, Any, Any]]:
        """The second pass: blocks in write order, each message once."""
        order = sorted(self._blocks, key=cmp_to_key(_write_order))
        if [b.offset for b in order] != [b.offset for b in self._blocks]:
            self._notes.append("chunks are not in the order they were written (their sequence numbers say "
                               "so): read in write order")
        seen: set[tuple[int, int, int, int]] = set()
        overlapping = _overlapping(order)
        for block in order:
            repeated, check = 0, id(block) in overlapping
            for message in _block_messages(buf, block):
                channel = self.channels.get(message.channel_id)
                if channel is None:
                    self._undefined += 1
                    continue
                if check:
                    key = (message.channel_id, message.sequence, message.log_time, zlib.crc32(message.data))
                    if key in seen:
                        repeated += 1
                        continue
                    seen.add(key)
                self.messages += 1
                self.last_log_time = max(self.last_log_time or 0, message.log_time)
                yield self.schemas.get(channel.schema_id), channel, message
            if repeated:
                self._repeats.append((block, repeated))

    # -- the report

    def _settle(self, buf: Any) -> None:
        """What was lost and what else is not as written, once everything has been read."""
        damage = [] if self.header is not None else ["the header record is unreadable"]
        damage += self._notes
        damage += [self._loss_text(buf, loss) for loss in self._losses]
        damage += [f"{self._chunk_name(offset, ordinal)}: {what}" for offset, ordinal, what in self._chunk_notes]
        damage += self._missing_chunks()
        damage += self._metadata_mismatches()
        if self._bad_indexes:
            damage.append(f"{len(self._bad_indexes)} message index records (the first at byte "
                          f"{self._bad_indexes[0]}) do not index their chunk: damaged (recover writes new ones)")
        if self._data_crc_failed and not damage:
            damage.append("the data section fails its CRC: a record without a CRC of its own (metadata, "
                          "message index) is damaged")
        if self._undefined:
            damage.append(f"{self._undefined} verified messages are on channels whose definition was in "
                          "damaged records: left out")
            self._lost_known += self._undefined
        for block, repeated in self._repeats:
            damage.append(f"{self._chunk_name(block.offset, None) if block.chunk else f'at byte {block.offset}'}: "
                          f"a duplicate of {repeated} messages already read (same channel, sequence, log time "
                          "and payload), dropped")
        if self.expected is not None and self.messages > self.expected:
            damage.append(f"{self.messages - self.expected} more messages than the summary counts")
        if self.expected is not None and self.messages < self.expected and not damage:
            damage.append(f"the summary counts {self.expected - self.messages} messages more than the file holds")
        self.damage = damage
        self.lost = bool(self._lost_known or self._lost_unknown
                         or (self.expected is not None and self.messages < self.expected))
        self.complete = not damage and self.cut_off is None and self.header is not None

    def _index_entries(self, start: int, stop: int) -> list[Any]:
        """The summary's chunk index entries of chunks that start in ``[start, stop)`` (offsets trusted)."""
        if not self._index_trusted:
            return []
        return [c for c in self._summary.chunk_indexes if start <= c.chunk_start_offset < stop]

    def _chunk_name(self, offset: int, ordinal: int | None, detail: str = "") -> str:
        """``chunk 2 of 3 (byte 211316, detail)``: its place by the index if it has one, else as read."""
        total = None
        if self._summary is not None and self._summary.statistics is not None:
            total = self._summary.statistics.chunk_count
        if self._index_trusted:
            offsets = sorted(c.chunk_start_offset for c in self._summary.chunk_indexes)
            if offset in offsets:
                ordinal = offsets.index(offset) + 1
        where = f"byte {offset}{', ' + detail if detail else ''}"
        if ordinal is None:
            return f"the chunk at {where}"
        return f"chunk {ordinal}{f' of {total}' if total else ''} ({where})"

    def _indexed_count(self, buf: Any, entry: Any) -> int | None:
        """The messages a chunk index entry's message indexes count (None if they do not read)."""
        count = 0
        for offset in entry.message_index_offsets.values():
            try:
                opcode, body, stop = _record(buf, offset, len(buf))
                if opcode != Opcode.MESSAGE_INDEX:
                    return None
                count += _message_index(bytes(buf[body:stop]))[1]
            except _Unreadable:
                return None
        return count

    def _loss_text(self, buf: Any, loss: _Loss) -> str:
        entries = self._index_entries(loss.offset, loss.end)
        if entries:   # the index says what was there
            loss.start_time = min(c.message_start_time for c in entries)
            loss.end_time = max(c.message_end_time for c in entries)
            counts = [self._indexed_count(buf, c) for c in entries]
            loss.messages = None if None in counts else sum(counts)
        bounded = False
        if self._index_trusted and loss.how and not entries:
            loss.messages = 0          # the index names no chunk there
        if loss.messages is None and not loss.how:   # a chunk left out: what its message indexes count
            loss.messages = _count_message_indexes(buf, loss.offset, loss.end, self._blocks)
        if loss.start_time is None:   # only its neighbours say when
            before = [b.end_time for b in self._blocks if b.end <= loss.offset and b.end_time is not None]
            after = [b.start_time for b in self._blocks if b.offset >= loss.end and b.start_time is not None]
            loss.start_time = before[-1] if before else None
            loss.end_time = after[0] if after else None
            if loss.messages is None:
                loss.messages = _count_message_indexes(buf, loss.offset, loss.end, self._blocks)
            bounded = True
        if loss.messages is None:
            self._lost_unknown = True
            lost = "the messages it held are lost (how many, nothing says)"
        else:
            self._lost_known += loss.messages
            lost = f"{loss.messages} messages lost" if loss.messages else "no message lost"
        span = f"{_seconds(loss.start_time)}–{_seconds(loss.end_time)} s"
        if not loss.how:
            tail = f"; the records after it, to byte {loss.end}, do not read either ({loss.tail})" if loss.tail else ""
            return (f"{self._chunk_name(loss.offset, loss.ordinal, f'log time {span}')}: {loss.why}; left out{tail}: "
                    f"{lost}")
        if entries:
            names = ", ".join(self._chunk_name(c.chunk_start_offset, None) for c in entries[:-1])
            names += (", " if names else "") + self._chunk_name(entries[-1].chunk_start_offset, None,
                                                                  f"log time {span}")
            return f"{names} unreadable ({loss.why}); read on from byte {loss.end}, {loss.how}: {lost}"
        when = f"between log time {span}" if bounded else f"log time {span}"
        records_lost = [m.name for m in self._summary.metadata_indexes if loss.offset <= m.offset < loss.end] \
            if self._index_trusted else []
        lost += "".join(f"; metadata record {name!r} lost" for name in records_lost)
        return (f"bytes {loss.offset}–{loss.end} unreadable ({loss.why}); read on from byte {loss.end}, {loss.how}; "
                f"{when}: {lost}")

    def _missing_chunks(self) -> list[str]:
        """Chunks the summary's index names that neither were read nor are covered by a loss."""
        if self._summary is None:
            return []
        read = {(b.chunk.start_time, b.chunk.end_time, b.chunk.uncompressed_size) for b in self._blocks if b.chunk}
        missing = []
        for k, entry in enumerate(sorted(self._summary.chunk_indexes, key=lambda c: c.chunk_start_offset)):
            if (entry.message_start_time, entry.message_end_time, entry.uncompressed_size) in read:
                continue
            if self._index_trusted and any(loss.offset <= entry.chunk_start_offset < loss.end
                                           for loss in self._losses):
                continue
            if not self._index_trusted and any(
                    loss.start_time == entry.message_start_time and loss.end_time == entry.message_end_time
                    for loss in self._losses if not loss.how):
                continue
            missing.append(f"chunk {k + 1} of {len(self._summary.chunk_indexes)} (log time "
                           f"{_seconds(entry.message_start_time)}–{_seconds(entry.message_end_time)} s, as the "
                           "summary's index has it) is not in the file")
            self._lost_unknown |= self.expected is None
        return missing

    def _metadata_mismatches(self) -> list[str]:
        """Metadata records (which carry no CRC) checked against the summary's index of them."""
        if self._summary is None:
            return []
        read = list(self._metadata_at.values())
        missing = []
        for m in self._summary.metadata_indexes:
            if (m.name, m.length) in read:
                read.remove((m.name, m.length))
            else:
                missing.append(f"the metadata record {m.name!r} of {m.length} bytes that the summary's index names "
                               "was not read intact")
        return missing

    def salvage_text(self) -> str:
        """One line: complete, cut off, or damaged, and how many messages were salvaged."""
        n = self.messages
        if self.damage:
            if self.expected is not None:
                lost = self.expected - n
                head = f"damaged file: salvaged {n} of {self.expected} messages"
                head += f" ({lost} lost)" if lost > 0 else ", none lost"
            elif self.lost:
                head = (f"damaged file: salvaged {n} messages ({'at least ' if self._lost_unknown else ''}"
                        f"{self._lost_known} lost)")
            else:
                head = f"damaged file: salvaged {n} messages, none known lost"
            if self.cut_off is not None:
                head += f"; the file is cut off at byte {self.cut_off}"
            return head
        if self.cut_off is not None:
            return (f"salvaged {n} messages up to log time {_seconds(self.last_log_time)} s from a file cut off at "
                    f"byte {self.cut_off}, before its summary (as a writer stopped before closing it leaves it)")
        if self._unchecked:
            return f"{n} messages (complete file; {self._unchecked} chunks carry no CRC and were not verified)"
        return f"{n} messages (complete file, every chunk's CRC verified)"

    def report(self) -> list[str]:
        """The salvage line, then one line for each thing that is not as written."""
        return [self.salvage_text(), *self.damage]

    def one_line(self, most: int = 3) -> str:
        """The report on one line (the first ``most`` items of damage)."""
        more = len(self.damage) - most
        return "; ".join([self.salvage_text(), *self.damage[:most]] + ([f"and {more} more"] if more > 0 else []))


def _verifies(buf: Any, pos: int, end: int, as_chunk: bool = False) -> bool:
    """Whether a record that salvage can trust starts at ``pos``: a chunk whose CRC verifies (``as_chunk``:
    whatever its opcode byte says), a metadata record that parses exactly, or the data end record."""
    try:
        if as_chunk or buf[pos] == Opcode.CHUNK:
            chunk = _chunk_header(buf, pos, end)
            if not chunk.length_ok or chunk.crc == 0:
                return False
            _unpack(buf, chunk)
            return True
        if as_chunk:
            return False
        opcode, body, stop = _record(buf, pos, end)
        if opcode == Opcode.METADATA:
            _parse(opcode, bytes(buf[body:stop]))
            return True
        return opcode == Opcode.DATA_END and stop - body == 4
    except _Unreadable:
        return False


def _block_messages(buf: Any, block: _Block) -> Iterator[records.Message]:
    if block.chunk is None:
        pos = block.offset
        while pos < block.end:
            _, body, pos = _record(buf, pos, block.end)
            yield _message(bytes(buf[body:pos]))
        return
    data, _ = _unpack(buf, block.chunk, block.compression)   # verified in the first pass: parsed as it was
    pos, size, fields = 0, len(data), _MESSAGE_FIELDS.size
    while pos < size:
        opcode, length = _RECORD_HEADER.unpack_from(data, pos)
        if opcode == Opcode.MESSAGE:
            channel_id, sequence, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(data, pos + 9)
            yield records.Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                                  publish_time=publish_time, data=data[pos + 9 + fields:pos + 9 + length])
        pos += 9 + length


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type``."""
    import importlib

    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _parameters(scan: McapScan) -> tuple[np.ndarray, float] | None:
    """Ŝ and the mass from the run's parameters record; None if there is none or it does not read."""
    for record in scan.metadata:
        if record.name == PARAMETERS_METADATA and "parameters" in record.metadata:
            try:
                params = json.loads(record.metadata["parameters"])
                s, mass = np.array(params["angular_momentum"], dtype=float), float(params["mass"])
                if s.shape == (3,) and np.all(np.isfinite(s)) and math.isfinite(mass) and mass > 0:
                    return messages.unit_or_zero(s), mass     # S = 0 (at T > 0): no S arrow
            except (ValueError, KeyError, TypeError):   # metadata records carry no CRC
                pass
            scan.damage.append("the run's parameters record does not read: S and the mass are taken from the "
                               "markers")
    return None


class _RunCollector:
    """The node's topics of a scan, keyed by (run, log time); a run ends where the pose stamps go back
    or a ``reset`` event comes."""

    def __init__(self) -> None:
        self.series: dict[str, dict[tuple[int, int], Any]] = {name: {} for name in READ_TOPICS}
        self.events: list[tuple[int, int, Any]] = []   # (run, log time, Event)
        self.marker_geometry: tuple | None = None      # ((run, log time), box scale, tip of the S arrow)
        self._run, self._last_pose, self._reset_pending = 0, None, False

    def add(self, schema: Any, channel: Any, message: Any) -> None:
        """Take one message if it is one of ours (foreign channels and undecodable messages are skipped)."""
        name = "~/" + channel.topic.rsplit("/", 1)[-1]   # the relative name, whatever the namespace
        if name not in self.series or schema is None or channel.message_encoding != "cdr" \
                or schema.encoding != "ros2msg":
            return   # foreign channels (JSON, schemaless, other types) are not ours
        try:
            self._add(name, schema, message)
        except Exception:   # a message that does not decode as its type: skip it, keep the rest
            return

    def _add(self, name: str, schema: Any, message: Any) -> None:
        from rclpy.serialization import deserialize_message

        from .cdr import read_float64_multiarray, read_pose_stamped

        key = (self._run, message.log_time)
        if name == messages.POSE.name:
            if self._reset_pending or (self._last_pose is not None and message.log_time < self._last_pose):
                self._run += 1
                self._reset_pending = False
                key = (self._run, message.log_time)
            self._last_pose = message.log_time
            _, (_, _, _, qx, qy, qz, qw) = read_pose_stamped(message.data)
            self.series[name][key] = (qw, qx, qy, qz)
        elif name in ARRAY_TOPICS:
            self.series[name][key] = read_float64_multiarray(message.data)
        elif name == messages.EVENTS.name:
            event = messages.event_from_message(deserialize_message(message.data, message_class(schema.name)))
            if event.kind == EventKind.RESET:
                self._reset_pending = True
            self.events.append((self._run + (1 if self._reset_pending else 0), message.log_time, event))
        elif name == messages.MARKERS.name and self.marker_geometry is None:
            msg = deserialize_message(message.data, message_class(schema.name))
            if len(msg.markers) > 4:
                self.marker_geometry = (key, msg.markers[0].scale, msg.markers[4].points[1])


def _body(params: tuple[np.ndarray, float] | None, collected: _RunCollector) -> tuple[np.ndarray, float]:
    """Ŝ and the mass: from the parameters metadata, else from the marker geometry, else (ẑ, 1)."""
    if params is not None:
        return params
    if collected.marker_geometry is None:
        return np.array([0.0, 0.0, 1.0]), 1.0
    key, scale, tip = collected.marker_geometry   # older recordings and recorder_node
    v = np.array([tip.x, tip.y, tip.z])
    moments = collected.series[messages.PRINCIPAL_MOMENTS.name]
    mass = mass_of_box(np.asarray(moments[key]), [scale.x, scale.y, scale.z]) if key in moments else 1.0
    return messages.unit_or_zero(v), mass


def _run_offsets(keys: list[tuple[int, int]]) -> tuple[np.ndarray, dict[int, float]]:
    """The timeline of the ticks ``keys`` and each run's offset: runs one after the other, each
    from the end of the previous one; the first on its own stamps (a recording that starts late, or
    whose first chunk was lost, is not moved to t = 0)."""
    runs = np.array([k[0] for k in keys])
    stamps = np.array([k[1] for k in keys]) * 1e-9
    offset = {}
    start = None
    for r in np.unique(runs):
        st = stamps[runs == r]
        start = st[0] if start is None else start
        offset[int(r)] = start - st[0]
        start += st[-1] - st[0] + (st[1] - st[0] if st.size > 1 else 0.0)
    return stamps + np.array([offset[int(r)] for r in runs]), offset


def read_run(path: str | Path) -> tuple[RunData, McapScan]:
    """The ticks of a recording of the node's topics (node, CLI or recorder_node) and its scan.

    Ticks are matched across topics by log time within a run; a run ends
    where the pose stamps go back (or a ``reset`` event comes), so runs
    between ``~/reset`` calls stay apart and follow each other on the timeline.
    """
    collected = _RunCollector()
    scan = McapScan(path)
    for schema, channel, message in scan.iter_messages():
        collected.add(schema, channel, message)
    pose, moments, inertia, energy = (collected.series[t.name] for t in (
        messages.POSE, messages.PRINCIPAL_MOMENTS, messages.INERTIA, messages.ENERGY))
    keys = sorted(set(pose) & set(moments) & set(inertia) & set(energy))
    if not keys:
        raise ParameterError("mcap", str(path), "a recording of sim_node's topics (pose, principal_moments, "
                             "inertia and energy at matching times); " + scan.one_line())
    s_hat, mass = _body(_parameters(scan), collected)
    # ~/temperature: [T] or [T, ℰ] per tick; NaN where a tick has none (recordings made before the topic)
    temperature = collected.series[messages.TEMPERATURE.name]
    thermal = np.full((len(keys), 2), np.nan)
    for row, k in enumerate(keys):
        values = temperature.get(k, ())
        thermal[row, :min(len(values), 2)] = values[:2]
    timeline, offset = _run_offsets(keys)
    placed = sorted((RecordedEvent(t * 1e-9 + offset.get(r, 0.0), e, r) for r, t, e in collected.events),
                    key=lambda e: (e.t, e.run))
    data = RunData(
        t=timeline,
        quaternion=np.array([pose[k] for k in keys]),
        moments=np.array([moments[k] for k in keys]),
        inertia=np.array([inertia[k] for k in keys]),
        energies=np.array([energy[k] for k in keys]),
        s_hat=s_hat, mass=mass, events=placed, temperature=thermal[:, 0], thermal_energy=thermal[:, 1],
    )
    return data, scan


def recover(source: str | Path, target: str | Path, overwrite: bool = False) -> McapScan:
    """Write the verified messages of ``source`` into a complete MCAP file ``target``; the scan says
    what was left out (``scan.lost``).

    Schemas, channels (with their metadata), messages and metadata records are
    kept as they were, messages in the order written and each once; the new
    file has a summary, statistics, chunk indexes and rosbag2's metadata record
    for the messages it holds. A source with no intact message is a
    ParameterError, and nothing is written.
    """
    from mcap.writer import CompressionType, Writer

    from ..core.outputs import open_output

    scan = McapScan(source)
    salvaged = list(scan.iter_messages())   # raises ParameterError for a file that is not MCAP
    if not salvaged:
        raise ParameterError("mcap", str(source), "a recording with at least one intact message; "
                             + scan.one_line())
    profile = scan.header.profile if scan.header is not None else (
        "ros2" if all(c.message_encoding == "cdr" for c in scan.channels.values()) else "")
    library = (scan.header.library if scan.header is not None else "") or "quasirigid_sim recover"
    # rosbag2's record counts the source's messages: kept only if the source was whole
    metadata = [r for r in scan.metadata if r.name != "rosbag2" or scan.complete]
    with open_output("out", target, overwrite) as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD, enable_data_crcs=True)   # metadata checked too
        writer.start(profile=profile, library=library)
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in scan.schemas.items()}
        channel_ids = {
            cid: writer.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
            for cid, c in scan.channels.items()}
        for _, channel, message in salvaged:
            writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        for record in metadata:
            writer.add_metadata(record.name, record.metadata)
        if profile == "ros2" and not any(r.name == "rosbag2" for r in metadata):
            writer.add_metadata("rosbag2", {"serialized_metadata": _bag_metadata(scan, salvaged, Path(target))})
        writer.finish()
    return scan


def _bag_metadata(scan: McapScan, salvaged: list, target: Path) -> str:
    """rosbag2's metadata YAML for the salvaged messages (a killed writer never wrote it)."""
    from .mcap_writer import bag_metadata

    counts: dict[int, int] = {}
    for _, channel, _ in salvaged:
        counts[channel.id] = counts.get(channel.id, 0) + 1
    times = [m.log_time for _, _, m in salvaged] or [0]
    topics = [BagTopic(c.topic, scan.schemas[c.schema_id].name if c.schema_id in scan.schemas else "",
                       c.metadata.get("offered_qos_profiles", ""), counts.get(cid, 0))
              for cid, c in scan.channels.items()]
    return bag_metadata(target.name, topics, min(times), max(times))
