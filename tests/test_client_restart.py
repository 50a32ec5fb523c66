"""The SDK with its default retries against a real server that restarts (issue 13): a
restarted server is ready after about 10 s, and the defaults must outlast that."""

from __future__ import annotations

import logging
import threading
import time

import pytest
from conftest_server import free_port, launch_server, stop_server, wait_ready
from motionsplice_client import (
    ConnectionLostError,
    RetryPolicy,
    SpliceClient,
    SpliceRequest,
    TransportError,
)

DOWN_S = 4.0  # plus the restarted server's own load: about 10 s without a ready server


def test_default_retries_outlast_a_server_restart():
    port = free_port()
    first = wait_ready(launch_server(port=port))
    request = SpliceRequest("walk", 16.0)
    restarted = {}

    def restart() -> None:
        stop_server(first)  # SIGTERM: streams closed 1012
        time.sleep(DOWN_S)
        restarted["at"] = time.monotonic()
        restarted["server"] = launch_server(port=port)

    try:
        with SpliceClient(first.base_url) as client:  # default RetryPolicy
            stream = client.stream(request, encoding="binary", pace="realtime", resume=True)
            frames = []
            for frame in stream:
                frames.append(frame)
                if frame.seq == 60:
                    threading.Thread(target=restart, daemon=True).start()
            # The stream resumed on the new server and got every frame once, in order.
            assert [f.seq for f in frames] == list(range(stream.header["frame_count"]))
            assert stream.resumes == 1
            outage_s = time.monotonic() - restarted["at"]
            # A REST call made while the server restarts is retried until it answers.
            stop_server(restarted.pop("server"))
            time.sleep(0.5)
            restarted["server"] = launch_server(port=port)
            assert client.clips().database
        assert outage_s > DOWN_S
    finally:
        if "server" in restarted:
            stop_server(restarted["server"])


def test_giving_up_says_so(caplog):
    port = free_port()  # nothing listens there
    policy = RetryPolicy(backoff_s=0.05, max_backoff_s=0.2, give_up_after_s=1.0)
    with (
        caplog.at_level(logging.WARNING, logger="motionsplice_client"),
        SpliceClient(f"http://127.0.0.1:{port}", retry=policy) as client,
    ):
        started = time.monotonic()
        with pytest.raises(TransportError, match=r"gave up after \d+ tries over [01]\.\d s"):
            client.clips()
        assert 0.5 < time.monotonic() - started < 2.0
    assert any(r.message == "giving up" for r in caplog.records)


def test_a_stream_that_cannot_resume_says_when_it_gave_up():
    server = wait_ready(launch_server())
    policy = RetryPolicy(backoff_s=0.05, max_backoff_s=0.2, give_up_after_s=1.0)
    try:
        with SpliceClient(server.base_url, retry=policy) as client:
            stream = client.stream(SpliceRequest("walk", 10.0), encoding="binary", resume=True)
            with pytest.raises(ConnectionLostError, match=r"resume failed \(gave up after \d+ tries over"):
                for frame in stream:
                    if frame.seq == 10:
                        stop_server(server)
    finally:
        stop_server(server)


def test_the_default_policy_retries_for_at_least_30_s_with_jitter():
    policy = RetryPolicy()
    assert policy.give_up_after_s >= 30 and policy.attempts is None
    waits = [policy.delay_s(i) for i in range(12)]
    assert max(waits) <= policy.max_backoff_s and len({round(w, 6) for w in waits}) == len(waits)
