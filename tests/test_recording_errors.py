"""Damaged recordings: the readers (``swarm.node.mcap_read``) raise one ``RecordingReadError``
naming the file and the damage, never the mcap library's, zstd's or ``struct``'s own errors; and
``cslam evaluate``, ``cslam replay`` and ``cslam view --recording`` turn it into one line on
stderr and exit code 2 (no traceback), ``view`` removing the ``--save`` file it had begun.

Damages: cut after 1000 bytes (``head -c 1000``), cut in the middle of the data, cut 10 bytes
short of the end, not MCAP at all (text, 5 bytes, empty), an MCAP file of another profile, and
chunks whose compressed bytes were altered (the file's ends and summary intact).
"""
from __future__ import annotations

import os
import subprocess

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from protocol.transport import free_tcp_port, loopback_endpoint
from swarm.cli.main import main
from swarm.node.mcap_read import RecordingReadError, check, read_entries, read_metadata, span_s
from tests.test_record import cslam
from tests.view_support import SEC, record, run

CUT, NOT_MCAP, CORRUPT = "cut short", "not an MCAP file", "corrupt MCAP data"


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A complete recording of ``view_support.run`` in 4 KiB chunks (several chunks)."""
    path = tmp_path_factory.mktemp("rec") / "good.mcap"
    record(path, run(1_700_000_000 * SEC), {"scenario": "paper-square", "seed": "1"}, chunk_bytes=4096)
    return path


def _chunks(path) -> list[tuple[int, int]]:
    """(start offset, length) of every chunk record, in file order."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def _damaged(good, tmp_path, how: str):
    data, path = good.read_bytes(), tmp_path / f"{how}.mcap"
    if how == "head1000":
        data = data[:1000]
    elif how == "middle":
        data = data[:len(data) // 2]
    elif how == "end":
        data = data[:-10]
    elif how == "text":
        data = b"not a recording\n" * 40
    elif how == "tiny":
        data = b"hello"
    elif how == "empty":
        data = b""
    elif how in ("last_chunk", "every_chunk"):
        data = bytearray(data)
        chunks = _chunks(good)
        for start, length in chunks[-1:] if how == "last_chunk" else chunks:
            for i in range(start + length - 40, start + length - 8):  # inside the compressed records
                data[i] ^= 0x5A
    path.write_bytes(bytes(data))
    return path


def test_the_fixture_is_a_multi_chunk_recording(good):
    check(good)
    assert len(_chunks(good)) >= 3 and len(list(read_entries(good))) == len(run(0))


@pytest.mark.parametrize("how, what", [("head1000", CUT), ("middle", CUT), ("end", CUT), ("text", NOT_MCAP),
                                       ("tiny", NOT_MCAP), ("empty", NOT_MCAP)])
def test_every_reader_names_the_damage(good, tmp_path, how, what):
    path = _damaged(good, tmp_path, how)
    for read in (check, lambda p: list(read_entries(p)), read_metadata, span_s,
                 lambda p: list(read_entries(p, log_time_order=False))):
        with pytest.raises(RecordingReadError) as err:
            read(path)
        assert err.value.what.startswith(what) and str(err.value).startswith(f"cannot read recording {path}: ")


def test_altered_chunks_pass_the_check_and_fail_the_read(good, tmp_path):
    path = _damaged(good, tmp_path, "last_chunk")
    check(path)  # ends, header and summary intact
    got = []
    with pytest.raises(RecordingReadError) as err:
        got.extend(read_entries(path))
    assert err.value.what.startswith(CORRUPT) and 0 < len(got) < len(run(0))  # part way through


def test_other_profiles_and_missing_files(tmp_path):
    foreign = tmp_path / "ros.mcap"
    with open(foreign, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        w.finish()
    with pytest.raises(RecordingReadError, match="not a cslam recording"):
        check(foreign)
    with pytest.raises(RecordingReadError, match="no such file"):
        check(tmp_path / "nothing.mcap")


def _one_error_line(capsys, cmd: str, path) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"cslam {cmd}: error: cannot read recording {path}: "), lines[0]
    return lines[0]


@pytest.mark.parametrize("how, what", [("head1000", CUT), ("middle", CUT), ("text", NOT_MCAP),
                                       ("every_chunk", CORRUPT)])
def test_evaluate_says_one_line_and_exits_2(good, tmp_path, capsys, how, what):
    path = _damaged(good, tmp_path, how)
    assert main(["evaluate", str(path), "--out", str(tmp_path / "ev"), "--no-plots"]) == 2
    assert what in _one_error_line(capsys, "evaluate", path)


@pytest.mark.parametrize("how, what", [("head1000", CUT), ("middle", CUT), ("text", NOT_MCAP)])
def test_replay_and_view_refuse_a_damaged_file_before_starting(good, tmp_path, capsys, how, what):
    path, rrd = _damaged(good, tmp_path, how), tmp_path / "out.rrd"
    assert main(["replay", str(path), "--no-multicast-scouting"]) == 2
    assert what in _one_error_line(capsys, "replay", path)
    assert main(["view", "--recording", str(path), "--save", str(rrd)]) == 2
    assert what in _one_error_line(capsys, "view", path)
    assert not rrd.exists()  # stopped before the Rerun stream (and its file) was made


def test_view_and_replay_meeting_a_corrupt_chunk_stop_there(good, tmp_path):
    """Real processes: view removes the .rrd it had begun; replay says how far it got."""
    path, rrd = _damaged(good, tmp_path, "last_chunk"), tmp_path / "part.rrd"
    view = subprocess.run(cslam("view", "--recording", str(path), "--save", str(rrd)), capture_output=True,
                          text=True, timeout=60)
    lines = view.stderr.strip().splitlines()
    assert view.returncode == 2 and len(lines) == 1 and CORRUPT in lines[0], view.stderr[-2000:]
    assert not rrd.exists()
    swarm, ep = f"bad{os.getpid()}{free_tcp_port()}", loopback_endpoint(free_tcp_port())
    replay = subprocess.run(cslam("replay", str(path), "--speed", "inf", "--swarm", swarm, "-m", "peer", "-l", ep,
                                  "--no-multicast-scouting"), capture_output=True, text=True, timeout=60)
    lines = replay.stderr.strip().splitlines()
    assert replay.returncode == 2 and "Traceback" not in replay.stderr, replay.stderr[-2000:]
    assert len(lines) == 1 and CORRUPT in lines[0] and "stopped after" in lines[0], lines
    assert int(lines[0].rsplit("stopped after ", 1)[1].split()[0]) > 0  # it had published the good part
