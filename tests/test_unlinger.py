"""protocol/unlinger.py: SO_LINGER cleared on TCP sockets, so closing a stuck link never blocks."""
from __future__ import annotations

import os
import socket
import struct
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.unlinger import LingerSweeper, _socket_of, clear_linger  # noqa: E402

LINGER_S = 1


def _linger(sock: socket.socket) -> tuple[int, int]:
    return struct.unpack("ii", sock.getsockopt(socket.SOL_SOCKET, socket.SO_LINGER, 8))


def _stuck_pair() -> tuple[socket.socket, socket.socket, socket.socket]:
    """A loopback TCP connection whose receiver never reads; the sender's buffers are full."""
    listener = socket.create_server(("127.0.0.1", 0))
    sender = socket.create_connection(listener.getsockname())
    receiver, _ = listener.accept()
    receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sender.setblocking(False)
    chunk = b"x" * 65536
    try:
        while True:
            sender.send(chunk)
    except BlockingIOError:
        pass
    sender.setblocking(True)
    sender.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, LINGER_S))
    return listener, sender, receiver


def _close_time(sock: socket.socket) -> float:
    t0 = time.monotonic()
    sock.close()
    return time.monotonic() - t0


def test_a_lingering_close_blocks_and_a_cleared_one_does_not():
    """The mechanism itself: unsent bytes + SO_LINGER on = close() blocks for the linger time."""
    listener, sender, receiver = _stuck_pair()
    try:
        assert _close_time(sender) >= 0.8 * LINGER_S  # what Zenoh's 10 s linger does to a worker
    finally:
        receiver.close(), listener.close()
    listener, sender, receiver = _stuck_pair()
    try:
        assert clear_linger(sender.fileno()) is True
        assert _linger(sender)[0] == 0
        assert _close_time(sender) < 0.2
    finally:
        receiver.close(), listener.close()


def test_clear_linger_kinds_of_descriptor(tmp_path):
    tcp = socket.socket()
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    unix = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    with open(tmp_path / "f", "wb") as fh, tcp, udp, unix:
        assert clear_linger(tcp.fileno()) is False  # TCP, no linger: nothing to do
        tcp.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 10))
        assert clear_linger(tcp.fileno()) is True and _linger(tcp)[0] == 0
        assert clear_linger(udp.fileno()) is None
        assert clear_linger(unix.fileno()) is None
        assert clear_linger(fh.fileno()) is None
        assert clear_linger(999_999) is None  # not open
        n_fds = len(os.listdir("/proc/self/fd"))
        for _ in range(50):
            clear_linger(fh.fileno())
        assert len(os.listdir("/proc/self/fd")) == n_fds  # no duplicate left open


def test_sweep_clears_new_sockets_once_and_leaks_no_descriptor():
    socks = [socket.socket() for _ in range(3)]
    try:
        sweeper = LingerSweeper()
        sweeper.sweep()  # whatever this process already has
        n_fds = len(os.listdir("/proc/self/fd"))
        for s in socks:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 10))
        assert sweeper.sweep() == 3
        assert all(_linger(s)[0] == 0 for s in socks)
        assert sweeper.sweep() == 0
        socks[0].setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 10))
        assert sweeper.sweep() == 0  # a socket once cleared is not looked at again
        assert len(os.listdir("/proc/self/fd")) == n_fds
    finally:
        for s in socks:
            s.close()


def test_the_period_backs_off_while_nothing_is_new_and_snaps_back_on_a_new_socket():
    sweeper = LingerSweeper(period_s=0.2, max_period_s=1.6)
    sweeper.sweep()
    sweeper.sweep()  # the same sockets again: nothing new
    assert not sweeper.met_new
    assert [sweeper.next_period(p) for p in (0.2, 0.4, 0.8, 1.6)] == [0.4, 0.8, 1.6, 1.6]
    sock = socket.socket()
    try:
        sweeper.sweep()
        assert sweeper.met_new and sweeper.next_period(1.6) == 0.2
        sweeper.sweep()
        assert not sweeper.met_new  # a TCP socket without linger, seen before, is not new
    finally:
        sock.close()


def test_sweep_without_proc_does_nothing(tmp_path):
    assert LingerSweeper(fd_dir=str(tmp_path / "missing")).sweep() == 0


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc")
def test_zenoh_links_end_up_without_linger():
    """Zenoh sets SO_LINGER on its TCP links; once a node process is prepared the sweeper clears them."""
    from protocol.transport import ZenohOptions, free_tcp_port, loopback_endpoint, open_session, prepare_process

    prepare_process()  # what `cslam robot` / `cslam world` do before their first session
    port = free_tcp_port()
    a = ZenohOptions(mode="peer", listen=(loopback_endpoint(port),), multicast_scouting=False)
    b = ZenohOptions(mode="peer", connect=(loopback_endpoint(port),), multicast_scouting=False)
    with open_session(a), open_session(b):
        deadline = time.monotonic() + 10
        while True:
            tcp = _tcp_sockets()
            if len(tcp) >= 3 and all(on == 0 for on in tcp.values()):
                break  # the listener and both ends of the link
            assert time.monotonic() < deadline, f"TCP sockets (fd: linger on) after 10 s: {tcp}"
            time.sleep(0.05)


def _tcp_sockets() -> dict[int, int]:
    out = {}
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        sock = _socket_of(fd)
        if sock is None:
            continue
        with sock:
            if sock.type == socket.SOCK_STREAM and sock.family in (socket.AF_INET, socket.AF_INET6):
                out[fd] = _linger(sock)[0]
    return out
