"""Rebuild a cut MCAP file (its writer was killed) as a complete, indexed one.

    info = recover_mcap("logs/cut.mcap", "logs/recovered.mcap")
    info["messages"], info["stopped"]       # messages kept; where and why the input ended

A writer that dies leaves a file without its summary section and footer. Readers that go
record by record (`read_print_log`, the `mcap` library's `StreamReader`) read such a file up to
the cut; readers that go by the index (the `mcap` library's `make_reader(...).iter_messages()`,
Foxglove) find no index and read nothing. `recover_mcap` walks the input record by record with
its own bounds checks (the `mcap` library's reader stops at the first record it cannot read,
and reads a cut chunk as one whole, damaged record) and writes every whole record before the
cut to a new file through `mcap.writer.Writer`, which adds the index, the statistics and the
footer. A chunk cut short is opened as far as it goes (uncompressed, zstd or lz4) and the whole
records in it kept; a whole chunk whose CRC does not match is skipped and counted. Any MCAP file
is taken, not only diwbench print logs; a `diwbench.recovery` metadata record says what was done.
"""

from __future__ import annotations

import datetime
import io
import os
import struct
import zlib
from typing import Any, Iterator

from diwbench.recording import schema as S
from diwbench.recording.writer import LogExistsError

MAGIC = b"\x89MCAP0\r\n"
_OP = {"header": 0x01, "footer": 0x02, "schema": 0x03, "channel": 0x04, "message": 0x05, "chunk": 0x06,
       "attachment": 0x09, "metadata": 0x0C, "data_end": 0x0F}
_KNOWN_OPS = set(range(0x01, 0x10))


class RecoverError(ValueError):
    """The input cannot be recovered (not MCAP, or the output is not allowed); names the file."""


def _walk(buf: bytes, pos: int, end: int) -> Iterator[tuple[int, int, bytes, bool]]:
    """(offset, opcode, body, whole) of each record in buf[pos:end]; the last one may be cut
    (whole False: its body is what there is). Stops at a byte that is no record's opcode."""
    while pos < end:
        if end - pos < 9:
            yield pos, buf[pos], b"", False
            return
        opcode = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        body_start = pos + 9
        if body_start + length > end:
            yield pos, opcode, buf[body_start:end], False
            return
        yield pos, opcode, buf[body_start:body_start + length], True
        pos = body_start + length


def _chunk_records(body: bytes, whole: bool) -> tuple[bytes, str | None]:
    """The decompressed records of a chunk record's body (as far as they go if it is cut), and
    what went wrong (None if nothing)."""
    head = 8 + 8 + 8 + 4 + 4
    if len(body) < head:
        return b"", "the chunk's header is cut"
    _, _, size, crc, clen = struct.unpack_from("<QQQII", body, 0)
    if len(body) < head + clen + 8:
        return b"", "the chunk's header is cut"
    compression = body[head:head + clen].decode("utf-8", "replace")
    (dlen,) = struct.unpack_from("<Q", body, head + clen)
    data = body[head + clen + 8:head + clen + 8 + dlen]
    cut = len(data) < dlen
    try:
        if compression == "":
            records = data
        elif compression == "zstd":
            import zstandard

            records = zstandard.ZstdDecompressor().decompressobj().decompress(data)
        elif compression == "lz4":
            import lz4.frame

            records = lz4.frame.LZ4FrameDecompressor().decompress(data)
        else:
            return b"", f"the chunk's compression {compression!r} is not one this reader knows"
    except Exception as err:  # a damaged compressed stream: keep nothing of it, say why
        if not cut:
            return b"", f"the chunk does not decompress ({type(err).__name__}: {err})"
        return b"", f"the cut chunk does not decompress ({type(err).__name__})"
    if not cut and whole and crc != 0 and zlib.crc32(records) != crc:
        return b"", "the chunk fails its CRC"
    return records, ("the chunk is cut" if cut or not whole else None)


def recover_mcap(src: str | os.PathLike, dst: str | os.PathLike, *, overwrite: bool = False) -> dict[str, Any]:
    """Write every whole record of the MCAP file `src` (schemas, channels, messages, metadata,
    attachments, also those of a cut last chunk) to a complete, indexed MCAP file `dst`.
    Returns what was kept and where the input stopped. RecoverError naming the file if `src` is
    missing or not MCAP; LogExistsError if `dst` exists (unless overwrite) or is `src`."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    src, dst = os.fspath(src), os.fspath(dst)
    if not os.path.isfile(src):
        raise RecoverError(f"{src}: no such file")
    if os.path.exists(dst) and os.path.samefile(src, dst):
        raise LogExistsError(f"{dst}: is the input file; write the recovered file to another path")
    if os.path.exists(dst) and not overwrite:
        raise LogExistsError(f"{dst}: a file exists there already (--force replaces it)")
    with open(src, "rb") as f:
        buf = f.read()
    if not buf.startswith(MAGIC):
        raise RecoverError(f"{src}: not an MCAP file (it does not start with the MCAP magic bytes)")

    def read(cls, body: bytes):
        stream = ReadDataStream(io.BytesIO(body))
        return cls.read(stream, len(body)) if cls is Message else cls.read(stream)

    header = None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    kept: list[tuple[str, Any]] = []  # in file order
    counts = {"messages": 0, "dropped_messages": 0, "skipped_chunks": 0, "salvaged_from_cut_chunk": 0}
    stopped, complete = None, False
    problems: list[str] = []

    def take(opcode: int, body: bytes, where: str, in_cut_chunk: bool = False) -> None:
        nonlocal header
        if opcode == _OP["header"]:
            header = read(Header, body)
        elif opcode == _OP["schema"]:
            rec = read(Schema, body)
            schemas.setdefault(rec.id, rec)
        elif opcode == _OP["channel"]:
            rec = read(Channel, body)
            if rec.id not in channels:
                channels[rec.id] = rec
                kept.append(("channel", rec))
        elif opcode == _OP["message"]:
            rec = read(Message, body)
            if rec.channel_id not in channels:
                counts["dropped_messages"] += 1
                return
            kept.append(("message", rec))
            counts["messages"] += 1
            counts["salvaged_from_cut_chunk"] += int(in_cut_chunk)
        elif opcode == _OP["metadata"]:
            kept.append(("metadata", read(Metadata, body)))
        elif opcode == _OP["attachment"]:
            kept.append(("attachment", read(Attachment, body)))

    for offset, opcode, body, whole in _walk(buf, len(MAGIC), len(buf)):
        if opcode not in _KNOWN_OPS:
            stopped = f"byte {offset}: 0x{opcode:02x} is no MCAP record's opcode (the data after it is not read)"
            break
        if opcode in (_OP["data_end"], _OP["footer"]):
            complete = True  # the summary section follows: everything was in the data section
            break
        if opcode == _OP["chunk"]:
            records, problem = _chunk_records(body, whole)
            if problem and whole:
                counts["skipped_chunks"] += 1
                problems.append(f"byte {offset}: {problem}; skipped")
                continue
            for _, inner_op, inner, inner_whole in _walk(records, 0, len(records)):
                if not inner_whole:
                    break
                try:
                    take(inner_op, inner, f"byte {offset}", in_cut_chunk=not whole)
                except Exception as err:  # noqa: BLE001 - a malformed record: stop the chunk, say so
                    problems.append(f"byte {offset}: a record in the chunk cannot be read ({type(err).__name__})")
                    break
            if not whole:
                stopped = f"byte {offset}: the file ends inside a chunk ({problem or 'cut'}); its whole records kept"
                break
            continue
        if not whole:
            stopped = f"byte {offset}: the file ends inside a record (opcode 0x{opcode:02x})"
            break
        try:
            take(opcode, body, f"byte {offset}")
        except Exception as err:  # noqa: BLE001 - a malformed record: stop here, say so
            stopped = f"byte {offset}: a record (opcode 0x{opcode:02x}) cannot be read ({type(err).__name__}: {err})"
            break
    else:
        stopped = f"byte {len(buf)}: the file ends without its data-end record and footer"

    tmp = f"{dst}.tmp{os.getpid()}"
    os.makedirs(os.path.dirname(os.path.abspath(dst)), exist_ok=True)
    schema_ids: dict[int, int] = {0: 0}
    channel_ids: dict[int, int] = {}
    with open(tmp, "wb") as out:
        w = Writer(out, compression=CompressionType.NONE)
        w.start(profile=header.profile if header else "", library=header.library if header else "")
        for kind, rec in kept:
            if kind == "channel":
                if rec.schema_id not in schema_ids:
                    sch = schemas.get(rec.schema_id)
                    schema_ids[rec.schema_id] = (w.register_schema(sch.name, sch.encoding, sch.data)
                                                 if sch is not None else 0)
                channel_ids[rec.id] = w.register_channel(rec.topic, rec.message_encoding, schema_ids[rec.schema_id],
                                                         dict(rec.metadata))
            elif kind == "message":
                w.add_message(channel_ids[rec.channel_id], log_time=rec.log_time, data=rec.data,
                              publish_time=rec.publish_time, sequence=rec.sequence)
            elif kind == "metadata":
                w.add_metadata(rec.name, dict(rec.metadata))
            elif kind == "attachment":
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
        info = {
            "input": src, "output": dst, "input_complete": complete, "stopped": stopped,
            "messages": counts["messages"], "salvaged_from_cut_chunk": counts["salvaged_from_cut_chunk"],
            "dropped_messages": counts["dropped_messages"], "skipped_chunks": counts["skipped_chunks"],
            "channels": len(channel_ids), "schemas": len(schema_ids) - 1,
            "metadata": sum(k == "metadata" for k, _ in kept), "attachments": sum(k == "attachment" for k, _ in kept),
            "problems": problems, "bytes_read": len(buf),
        }
        w.add_metadata(S.RECOVERY_METADATA_NAME, {
            "recovered_from": os.path.basename(src),
            "recovered_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "stopped": stopped or "", "messages": str(counts["messages"]),
            "skipped_chunks": str(counts["skipped_chunks"]), "dropped_messages": str(counts["dropped_messages"])})
        w.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, dst)
    return info
