"""The compute pool's admission (server/compute.py) on real servers: a full queue answers 503 at
once, one client cannot hold more than its share of jobs or CPU seconds, others still get theirs.

Clients bind their own loopback addresses (127.0.0.N): the server budgets per address."""

from __future__ import annotations

import asyncio
import json

import httpx
import pytest
import websockets
from conftest_server import launched_together, wait_ready


@pytest.fixture(scope="module")
def _servers():
    tight_pool = {"compute_workers": "1", "compute_queue": "1"}
    per_client = {"compute_jobs_per_client": "2", "compute_budget_s_per_min": "0.5", "compute_queue": "64"}
    with launched_together(tight_pool=tight_pool, per_client=per_client) as servers:
        yield servers


@pytest.fixture(scope="module")
def tight_pool(_servers):
    return wait_ready(_servers["tight_pool"])


@pytest.fixture(scope="module")
def per_client(_servers):
    return wait_ready(_servers["per_client"])


def fresh_splice(k: int, duration_s: float = 59.0) -> dict:
    """A splice no cache holds (a distinct duration): it must be computed. Long by default, so
    the first ones are still running when the last of a burst arrives."""
    return {"locomotion": "walk", "duration_s": duration_s + k / 1000}


def client_at(base_url: str, address: str) -> httpx.AsyncClient:
    return httpx.AsyncClient(base_url=base_url, transport=httpx.AsyncHTTPTransport(local_address=address), timeout=120)


async def _post_all(base_url: str, bodies: list[tuple[str, dict]]) -> list[tuple[int, httpx.Response]]:
    """POST each (address, body) at once; returns (completion order, response) in the order given."""
    done = 0

    async def post(address: str, body: dict) -> tuple[int, httpx.Response]:
        nonlocal done
        async with client_at(base_url, address) as c:
            r = await c.post("/v1/splices", json=body)
        done += 1
        return done, r

    return await asyncio.gather(*(post(a, b) for a, b in bodies))


def test_a_full_compute_queue_answers_503_with_retry_after_before_any_splice_finishes(tight_pool):
    # One thread, one queued: of 8 fresh splices from 8 clients, 2 are computed, the rest refused at once.
    bodies = [(f"127.0.0.{40 + i}", fresh_splice(i)) for i in range(8)]
    answers = asyncio.run(_post_all(tight_pool.base_url, bodies))
    refused = [(order, r) for order, r in answers if r.status_code == 503]
    served = [(order, r) for order, r in answers if r.status_code == 200]
    assert len(served) == 2 and len(refused) == 6, [r.status_code for _, r in answers]
    assert all(r.json()["error"]["code"] == "busy" and r.headers["retry-after"] == "1" for _, r in refused)
    assert max(order for order, _ in refused) < min(order for order, _ in served)
    # Capacity comes back with the splices done.
    assert httpx.post(tight_pool.base_url + "/v1/splices", json=fresh_splice(99), timeout=120).status_code == 200


def test_one_client_holds_at_most_its_jobs_while_another_is_served(per_client):
    greedy = [("127.0.0.51", fresh_splice(i)) for i in range(6)]
    other = [("127.0.0.52", fresh_splice(100))]
    answers = asyncio.run(_post_all(per_client.base_url, greedy + other))
    statuses = [r.status_code for _, r in answers]
    assert sorted(statuses[:6]) == [200, 200, 429, 429, 429, 429] and statuses[6] == 200, statuses
    busy = [r for _, r in answers[:6] if r.status_code == 429]
    assert all(r.json()["error"]["code"] == "compute_busy" and "retry-after" in r.headers for r in busy)


def test_a_spent_compute_budget_is_429_for_that_client_only(per_client):
    async def scenario() -> tuple[list[httpx.Response], httpx.Response]:
        answers = []
        async with client_at(per_client.base_url, "127.0.0.53") as c:
            for k in range(200):  # 0.5 CPU s a minute: a 50 s splice costs some 10-40 ms of it
                r = await c.post("/v1/splices", json=fresh_splice(1000 + k, 50.0))
                answers.append(r)
                if r.status_code != 200:
                    break
        async with client_at(per_client.base_url, "127.0.0.54") as c:
            other = await c.post("/v1/splices", json=fresh_splice(300, 50.0))
        return answers, other

    answers, other = asyncio.run(scenario())
    last = answers[-1]
    assert last.status_code == 429 and last.json()["error"]["code"] == "compute_budget", last.text
    assert int(last.headers["retry-after"]) >= 1 and last.json()["error"]["details"]["retry_after_s"] > 0
    assert all(r.status_code == 200 for r in answers[:-1]) and len(answers) >= 2
    assert other.status_code == 200


def test_a_stream_update_over_the_budget_is_refused_and_the_stream_goes_on(per_client):
    async def spend_budget(address: str) -> None:
        async with client_at(per_client.base_url, address) as c:
            for k in range(200):
                if (await c.post("/v1/splices", json=fresh_splice(2000 + k, 50.0))).status_code == 429:
                    return
        raise AssertionError("the budget was never spent")

    async def scenario() -> tuple[list[dict], int]:
        controls = []
        async with websockets.connect(per_client.ws_url, local_addr=("127.0.0.55", 0)) as ws:
            request = {"locomotion": "walk", "duration_s": 8.0, "on_unreachable": "clamp"}
            await ws.send(json.dumps({"type": "start", "request": request, "encoding": "binary"}))
            assert json.loads(await ws.recv())["type"] == "header"

            async def read() -> None:
                async for message in ws:
                    if isinstance(message, str):
                        controls.append(json.loads(message))

            reader = asyncio.create_task(read())
            await spend_budget("127.0.0.55")  # the same client, over REST, while its stream plays
            await ws.send(json.dumps({"type": "update", "hand": "left", "target": [0.4, 1.2, 1.0]}))
            await reader
            return controls, ws.close_code

    controls, close_code = asyncio.run(scenario())
    acks = [c for c in controls if c["type"] == "ack"]
    assert close_code == 1000 and controls[-1]["type"] == "end", controls
    assert len(acks) == 1 and acks[0]["applied"] is False and acks[0]["error"]["code"] == "compute_budget"
