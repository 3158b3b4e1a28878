"""`diwbench log --recover`: a cut MCAP file becomes a complete, indexed one that the `mcap`
library's readers (indexed and streaming) read fully, for our logs and for files of other writers."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from diwbench.recording import PrintLogWriter, read_print_log
from diwbench.recording.recover import RecoverError, recover_mcap
from diwbench.recording.writer import LogExistsError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _printer_log(path, steps=12):
    with PrintLogWriter(path, source="printer", task="Outline-v0", slice=0) as log:
        for t in range(steps):
            log.write_gcode("sent", f"N{t + 2} G1 X{t:.3f} F60*{t % 97}", 0.1 * t)
            log.write_gcode("received", "ok", 0.1 * t + 0.01)
            log.write_step(step=t, time_s=0.1 * (t + 1), action=[0, 0], speed_mm_s=1, offset_mm=0,
                           nozzle_mm=[t, 0, 0.25], done=t == steps - 1, view=np.full((8, 8, 3), t, np.uint8))
        log.write_heightfield(time_s=0.1 * steps, height_mm=np.full((6, 6), 0.2), cell_mm=0.1)
        log.write_summary(steps=steps, finished=True)


def _key(channel, message):
    return channel.topic, message.log_time, message.sequence, bytes(message.data)


def _indexed(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        return summary, [_key(c, m) for _, c, m in reader.iter_messages(log_time_order=False)]


def _streamed(path, cut=False):
    """The messages the mcap library's streaming reader gives, in file order (for a cut file:
    those before the record it stops at)."""
    channels, out = {}, []
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if type(record).__name__ == "Channel":
                    channels[record.id] = record
                elif type(record).__name__ == "Message":
                    out.append(_key(channels[record.channel_id], record))
        except Exception:  # noqa: BLE001 - a cut file ends the stream with an error
            if not cut:
                raise
    return out


def test_files_cut_anywhere_recover_to_a_prefix_that_indexed_and_streaming_readers_read(tmp_path):
    full = tmp_path / "full.mcap"
    _printer_log(full)
    data = full.read_bytes()
    _, every = _indexed(full)
    assert len(every) == 12 * 5 + 2  # per step: two G-code lines, view, nozzle, step; then grid, summary
    seen = set()
    for cut in np.linspace(40, len(data) - 1, 41).astype(int):
        part, out = tmp_path / "cut.mcap", tmp_path / "rec.mcap"
        part.write_bytes(data[:cut])
        info = recover_mcap(part, out, overwrite=True)
        summary, indexed = _indexed(out)
        streamed = _streamed(out)
        assert summary is not None and summary.statistics.message_count == info["messages"] == len(indexed)
        assert sorted(indexed) == sorted(streamed)
        assert streamed == every[:len(streamed)]  # a prefix: nothing invented, nothing reordered
        assert (info["stopped"] is None) == info["input_complete"]
        if info["messages"]:
            log = read_print_log(out)
            assert log.complete and log.recovery is not None
            steps = sum(1 for k in streamed if k[0] == "/diw/step")
            assert log.steps == steps and np.array_equal(log.nozzle_mm[:, 0], np.arange(steps))
            assert log.views is None or log.views.shape[0] == steps
        seen.add(info["messages"])
    assert len(seen) >= 20  # the cuts fall between many different messages
    # the whole file recovers to every message
    info = recover_mcap(full, tmp_path / "all.mcap")
    assert info["input_complete"] and _indexed(tmp_path / "all.mcap")[1] == every


def test_a_cut_file_has_no_index_until_recovered(tmp_path):
    full = tmp_path / "full.mcap"
    _printer_log(full)
    data = full.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    with open(tmp_path / "cut.mcap", "rb") as f:
        try:
            n = sum(1 for _ in make_reader(f).iter_messages())
        except Exception:  # noqa: BLE001 - the indexed reader refuses a file without a footer
            n = 0
    assert n < len(_streamed(tmp_path / "cut.mcap", cut=True))
    recover_mcap(tmp_path / "cut.mcap", tmp_path / "rec.mcap")
    assert len(_indexed(tmp_path / "rec.mcap")[1]) >= len(_streamed(tmp_path / "cut.mcap", cut=True)) > 0


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD, CompressionType.LZ4])
def test_the_whole_messages_of_a_cut_chunk_of_another_writer_are_kept(tmp_path, compression):
    """A writer with large chunks (the mcap library's default 1 MiB, compressed): a cut in the
    middle of its one chunk still keeps the messages written whole before the cut."""
    path = tmp_path / "other.mcap"
    rng = np.random.default_rng(0)
    payloads = [rng.integers(0, 256, 3000, dtype=np.uint8).tobytes() for _ in range(60)]
    with open(path, "wb") as f:
        w = Writer(f, compression=compression)
        w.start(profile="x", library="another writer")
        sid = w.register_schema("raw", "", b"")
        cid = w.register_channel("/raw", "octet-stream", sid)
        for i, p in enumerate(payloads):
            w.add_message(cid, log_time=i * 1000, data=p, publish_time=i * 1000, sequence=i)
        w.finish()
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    info = recover_mcap(tmp_path / "cut.mcap", tmp_path / "rec.mcap")
    _, indexed = _indexed(tmp_path / "rec.mcap")
    assert info["salvaged_from_cut_chunk"] == len(indexed) >= 20
    assert [k[3] for k in indexed] == payloads[: len(indexed)]
    with open(tmp_path / "rec.mcap", "rb") as f:
        header = next(iter(StreamReader(f).records))
    assert header.profile == "x" and header.library == "another writer"


def test_a_damaged_chunk_is_skipped_and_the_rest_kept(tmp_path):
    full = tmp_path / "full.mcap"
    _printer_log(full, steps=6)
    data = bytearray(full.read_bytes())
    _, every = _indexed(full)
    i = data.find(b'"step":2,')  # inside the chunk of step 2
    data[i + 1] ^= 0xFF
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    info = recover_mcap(tmp_path / "bad.mcap", tmp_path / "rec.mcap")
    assert info["skipped_chunks"] == 1 and "CRC" in info["problems"][0] and info["input_complete"]
    _, kept = _indexed(tmp_path / "rec.mcap")
    assert len(kept) == len(every) - 3 and not any(b'"step":2,' in k[3] for k in kept)


def test_bad_arguments_are_refused_by_name(tmp_path):
    with pytest.raises(RecoverError, match="none.mcap: no such file"):
        recover_mcap(tmp_path / "none.mcap", tmp_path / "out.mcap")
    (tmp_path / "text.mcap").write_text("hello")
    with pytest.raises(RecoverError, match="text.mcap: not an MCAP file"):
        recover_mcap(tmp_path / "text.mcap", tmp_path / "out.mcap")
    _printer_log(tmp_path / "a.mcap", steps=2)
    with pytest.raises(LogExistsError, match="is the input file"):
        recover_mcap(tmp_path / "a.mcap", tmp_path / "a.mcap", overwrite=True)
    (tmp_path / "exists.mcap").write_bytes(b"keep me")
    with pytest.raises(LogExistsError, match="exists.mcap: a file exists there already"):
        recover_mcap(tmp_path / "a.mcap", tmp_path / "exists.mcap")
    assert (tmp_path / "exists.mcap").read_bytes() == b"keep me"


def test_log_recover_command(tmp_path, capsys):
    from diwbench.cli import main

    _printer_log(tmp_path / "full.mcap")
    data = (tmp_path / "full.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    out = tmp_path / "rec.mcap"
    assert main(["log", "--recover", str(tmp_path / "cut.mcap"), str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["messages"] > 0 and info["output"] == str(out)
    assert main(["log", "--recover", str(tmp_path / "cut.mcap"), str(out)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "a file exists there already (--force replaces it)" in err and "Traceback" not in err
    assert main(["log", "--recover", str(tmp_path / "cut.mcap"), str(out), "--force"]) == 0
    capsys.readouterr()
    assert main(["log", str(out)]) == 0
    assert "recovered from a cut one" in " ".join(capsys.readouterr().err.split())
    assert main(["log", "--recover", str(tmp_path / "none.mcap"), str(tmp_path / "x.mcap")]) == 2
    assert "none.mcap: no such file" in " ".join(capsys.readouterr().err.split())
    assert main(["log"]) == 2
    assert "FILE is required" in capsys.readouterr().err


def test_a_killed_writer_recovers_in_full(tmp_path):
    path = tmp_path / "killed.mcap"
    code = (f"import numpy as np, os\nfrom diwbench.recording import PrintLogWriter\n"
            f"w = PrintLogWriter({str(path)!r}, source='printer', task='Outline-v0', slice=0)\n"
            f"for t in range(9):\n"
            f"    w.write_gcode('sent', 'G1 X%d' % t, 0.1 * t)\n"
            f"    w.write_step(step=t, time_s=0.1 * (t + 1), action=[0, 0], speed_mm_s=1, offset_mm=0,\n"
            f"                 nozzle_mm=[t, 0, 0.25], done=False, view=np.full((8, 8, 3), t, np.uint8))\n"
            f"os._exit(3)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 3, r.stderr
    info = recover_mcap(path, tmp_path / "rec.mcap")
    assert info["messages"] == 9 * 4 and info["problems"] == []
    _, indexed = _indexed(tmp_path / "rec.mcap")
    assert [k for k in indexed if k[0] == "/diw/step"] == [k for k in _streamed(path, cut=True) if k[0] == "/diw/step"]
    assert read_print_log(tmp_path / "rec.mcap").steps == 9
