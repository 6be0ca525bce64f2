"""The TCP BAP stream (jaxmocap.io.stream) and ``jaxmocap listen``, on loopback.

Every socket has a timeout and every port is chosen by the OS (bind to port 0).
"""

import argparse
import logging
import socket
import threading
import time

import numpy as np
import pytest

from jaxmocap.commands import listen
from jaxmocap.io import BapClient, BapServer, parse_host_port, read_bap
from jaxmocap.io.bap import angles_to_bap, parse_header

from conftest import random_valid_angles

TIMEOUT = 5.0


def _wait(cond, timeout=TIMEOUT):
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def _raw_client(server, rcvbuf=None):
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf is not None:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(TIMEOUT)
    s.connect(server.address)
    return s


def test_parse_host_port():
    assert parse_host_port("127.0.0.1:5000") == ("127.0.0.1", 5000)
    assert parse_host_port("[::1]:80") == ("::1", 80)
    for bad in ("localhost", "host:", ":5000", "host:0", "host:70000", "host:ab"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_host_port(bad)


def test_client_receives_every_frame_in_order(rng):
    a = random_valid_angles(rng, 30)
    with BapServer(port=0, fps=30, name="test run") as server:
        assert server.address[0] == "127.0.0.1"  # loopback unless told otherwise
        with BapClient(*server.address, timeout_s=TIMEOUT) as client:
            assert client.header.fps == 30 and client.header.name == "test_run" and client.header.n_frames == 0
            assert server.wait_for_clients(1, TIMEOUT)
            for t in range(30):
                assert server.send(t, a[t]) == 1
            server.close()  # flushes the queues, then ends the stream
            frames = list(client)
    assert [f.frame_index for f in frames] == list(range(30))
    got = np.stack([f.angles for f in frames])
    assert np.array_equal(angles_to_bap(got), angles_to_bap(a))
    assert np.abs(got - a).max() <= 1e-5
    (st,) = server.stats()
    assert st.sent == 30 and st.dropped == 0 and st.malformed == 0


def test_client_disconnecting_mid_stream_does_not_disturb_send_or_others(rng):
    a = random_valid_angles(rng, 1)[0]
    with BapServer(port=0, queue_size=256) as server:
        leaver = BapClient(*server.address, timeout_s=TIMEOUT)
        stayer = BapClient(*server.address, timeout_s=TIMEOUT)
        assert server.wait_for_clients(2, TIMEOUT)
        for t in range(5):
            server.send(t, a)
        assert [leaver.recv().frame_index for _ in range(2)] == [0, 1]
        leaver.close()  # mid-stream, with frames still queued for it
        t = 5
        # keep sending: the dead connection is noticed (write error) and dropped, no exception here
        while server.n_clients > 1 and t < 5000:
            server.send(t, a)
            t += 1
            time.sleep(0.001)
        assert server.n_clients == 1
        for _ in range(5):
            server.send(t, a)
            t += 1
        server.close()
        got = [f.frame_index for f in stayer]
        stayer.close()
    assert got == list(range(t))
    stats = server.stats()
    assert len(stats) == 2 and not any(s.connected for s in stats)
    assert sorted(s.sent for s in stats)[1] == t


def test_slow_client_never_blocks_send_and_counts_drops(rng):
    a = random_valid_angles(rng, 1)[0]
    worst = 0.0

    def timed_send(t):
        nonlocal worst
        t0 = time.perf_counter()
        server.send(t, a)
        worst = max(worst, time.perf_counter() - t0)

    # A blocking send would wait for the client (up to client_timeout_s = 30 s); the bound
    # at the end only allows for scheduling noise on a shared machine.
    with BapServer(port=0, queue_size=8, client_timeout_s=30.0) as server:
        slow = _raw_client(server, rcvbuf=4096)  # never reads
        assert server.wait_for_clients(1, TIMEOUT)
        # Fill its socket: send until its sender thread has made no progress for a while.
        t, last_sent, still = 0, -1, 0
        while still < 50 and t < 20000:
            timed_send(t)
            t += 1
            time.sleep(0.001)
            sent = server.stats()[0].sent
            still = still + 1 if sent == last_sent else 0
            last_sent = sent
        assert still >= 50, "the client's socket never filled"
        slow_before = server.stats()[0]
        # every frame is accounted for: sent, dropped, queued (8) or being written (1)
        assert slow_before.dropped > 0 and slow_before.sent + slow_before.dropped + 8 + 1 == t
        # A well-behaved client connecting now gets the frames sent from now on.
        with BapClient(*server.address, timeout_s=TIMEOUT) as good:
            assert server.wait_for_clients(2, TIMEOUT)
            first = t
            for _ in range(10):
                timed_send(t)
                t += 1
                time.sleep(0.002)
            slow_after, good_stats = server.stats()
            # (its kernel buffers may still take a frame or two as TCP windows settle)
            assert slow_after.connected and slow_after.dropped >= slow_before.dropped + 5
            server.close(flush_timeout_s=2.0)
            got = [f.frame_index for f in good]
        slow.close()
    assert got == sorted(got) and set(got) <= set(range(first, t))
    assert len(got) == 10 - good_stats.dropped and good_stats.dropped <= 2
    assert worst < 0.5, f"send blocked for {worst * 1e3:.1f} ms"


def test_client_that_stops_reading_is_disconnected_after_the_timeout(rng, caplog):
    a = random_valid_angles(rng, 1)[0]
    caplog.set_level(logging.WARNING, logger="jaxmocap.io.stream")
    with BapServer(port=0, queue_size=4, client_timeout_s=0.3) as server:
        slow = _raw_client(server, rcvbuf=4096)
        assert server.wait_for_clients(1, TIMEOUT)
        t = 0
        while server.n_clients > 0 and t < 5000:
            server.send(t, a)
            t += 1
            time.sleep(0.001)
        assert server.n_clients == 0 and server.dropped > 0
        server.send(t, a)  # no clients: still fine
        slow.close()
    assert "did not read" in caplog.text


def test_garbage_from_a_client_is_ignored_and_logged(rng, caplog):
    a = random_valid_angles(rng, 1)[0]
    caplog.set_level(logging.WARNING, logger="jaxmocap.io.stream")
    with BapServer(port=0) as server:
        raw = _raw_client(server)
        other = BapClient(*server.address, timeout_s=TIMEOUT)
        assert server.wait_for_clients(2, TIMEOUT)
        raw.sendall(b"\x00\xff\xfe binary junk\nGET / HTTP/1.0\n# a comment is fine\n\n" + b"A" * 5000 + b"\nPING\n")
        assert _wait(lambda: any(s.malformed >= 3 for s in server.stats()))
        # the PING follows the third malformed line: wait for its answer before sending
        # and closing (under load the server's reader had not reached it yet)
        data = b""
        while b"# PONG\n" not in data:
            chunk = raw.recv(65536)
            assert chunk, "the server closed the connection without answering the PING"
            data += chunk
        for t in range(3):
            server.send(t, a)
        server.close()
        while chunk := raw.recv(65536):
            data += chunk
        raw.close()
        got = [f.frame_index for f in other]
        other.close()
    lines = data.decode("ascii").splitlines()
    assert parse_header(lines[0]).version == "3.1"
    assert "# PONG" in lines  # the well-formed PING was answered
    frames = [ln for ln in lines[1:] if not ln.startswith("#")]
    assert len(frames) == 6 and [int(v.split()[0]) for v in frames[1::2]] == [0, 1, 2]
    assert got == [0, 1, 2]
    raw_stats = next(s for s in server.stats() if s.malformed)
    assert raw_stats.malformed == 3 and raw_stats.sent == 3  # junk, HTTP line, over-long line
    assert "malformed input" in caplog.text and "binary junk" in caplog.text


def test_bad_calls():
    with BapServer(port=0) as server:
        with pytest.raises(ValueError, match="not finite"):
            server.send(0, np.full(20, np.nan))
        with pytest.raises(ValueError, match="20 joint angles"):
            server.send(0, np.zeros(3))
        port = server.port
        with pytest.raises(OSError, match="cannot listen"):
            BapServer(port=port)  # already in use
    server.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        server.send(0, np.zeros(20))
    with pytest.raises(ValueError, match="queue_size"):
        BapServer(port=0, queue_size=0)
    with pytest.raises(OSError, match="cannot connect"):
        BapClient("127.0.0.1", port, timeout_s=1.0, connect_timeout_s=1.0)


def _listen(argv):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command", required=True)
    listen.register(sub)
    args = parser.parse_args(["listen"] + argv)
    return args.func(args)


def _serve_in_background(server, angles, n_clients=1):
    def run():
        server.wait_for_clients(n_clients, TIMEOUT)
        for t, a in enumerate(angles):
            server.send(t, a)
            time.sleep(0.001)
        server.close()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def test_listen_records_and_prints_frames(tmp_path, rng, capsys):
    a = random_valid_angles(rng, 4)
    server = BapServer(port=0, fps=15, name="live")
    th = _serve_in_background(server, a)
    out = tmp_path / "rec.bap"
    rc = _listen([f"127.0.0.1:{server.port}", "--out", str(out), "--timeout", str(TIMEOUT)])
    th.join(TIMEOUT)
    assert rc == 0
    seq = read_bap(out)
    assert seq.n_frames == 4 and seq.fps == 15 and seq.name == "live"
    assert np.abs(seq.angles() - a).max() <= 1e-5
    printed = capsys.readouterr()
    lines = printed.out.splitlines()
    assert lines[0].startswith("# frame vl5_torsion")
    assert [int(ln.split()[0]) for ln in lines[1:]] == [0, 1, 2, 3]
    assert np.allclose([float(v) for v in lines[1].split()[1:]], np.degrees(a[0]), atol=1e-3)
    assert "received 4 frames" in printed.err


def test_listen_stops_after_n_frames_and_reports_bad_input(tmp_path, rng, capsys):
    a = random_valid_angles(rng, 50)
    server = BapServer(port=0)
    th = _serve_in_background(server, a)
    assert _listen([f"127.0.0.1:{server.port}", "--frames", "3", "--quiet", "--out", str(tmp_path / "r.bap")]) == 0
    th.join(TIMEOUT)
    assert read_bap(tmp_path / "r.bap").n_frames == 3
    assert capsys.readouterr().out == ""
    with pytest.raises(ValueError, match="HOST:PORT"):
        _listen(["nowhere"])
    with pytest.raises(OSError, match="cannot connect"):
        _listen([f"127.0.0.1:{server.port}"])  # closed by now


def test_listen_reports_an_unwritable_output(tmp_path, rng):
    server = BapServer(port=0)
    th = _serve_in_background(server, random_valid_angles(rng, 3))
    with pytest.raises(OSError, match="cannot write BAP file .*folder exists"):
        _listen([f"127.0.0.1:{server.port}", "--out", str(tmp_path / "missing" / "r.bap"), "--timeout", "5"])
    th.join(TIMEOUT)
    server.close()


def test_listen_waits_for_a_tracker_that_starts_later(tmp_path, rng):
    import socket
    import time

    with socket.socket() as s:  # a free port, nobody listening yet
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    a = random_valid_angles(rng, 3)
    box = {}

    def start_later():
        time.sleep(0.8)
        box["server"] = BapServer(port=port)
        box["thread"] = _serve_in_background(box["server"], a)

    starter = threading.Thread(target=start_later, daemon=True)
    starter.start()
    out = tmp_path / "late.bap"
    assert _listen([f"127.0.0.1:{port}", "--wait", "10", "--quiet", "--out", str(out), "--timeout", str(TIMEOUT)]) == 0
    starter.join(TIMEOUT)
    box["thread"].join(TIMEOUT)
    assert read_bap(out).n_frames == 3
    with pytest.raises(ValueError, match="--wait"):
        _listen([f"127.0.0.1:{port}", "--wait", "-1"])
