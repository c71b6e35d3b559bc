"""Counters: lock-free tallies count every bump from many threads, and reading them does not bump them."""

import threading
import time

import pytest

from hilo.core import health
from hilo.core.health import Counters, Tally


def test_tally_counts_concurrent_bumps_and_reads_without_bumping():
    t = Tally()
    assert t.value == 0
    n_threads, n_each = 8, 20_000

    def bump():
        for _ in range(n_each):
            t.bump()

    threads = [threading.Thread(target=bump) for _ in range(n_threads)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert t.value == n_threads * n_each
    assert t.value == n_threads * n_each  # a read is not a bump
    assert t.bump() == n_threads * n_each  # bump returns the count before it: a sequence number from 0


def test_health_sums_tallies_and_dict_counts_per_key():
    c = Counters("svc")
    rx = c.tally_in("hilo/r/a")
    tx = c.tally_out("hilo/r/b")
    for _ in range(30):
        rx.bump()
    for _ in range(10):
        tx.bump()
    c.count_in("hilo/r/a")  # a wildcard subscription counting the same key the locked way
    c.count_in("hilo/r/c")
    time.sleep(0.05)
    h = c.health()
    assert h.received == 32 and h.published == 10
    assert h.rate_in_hz["hilo/r/a"] > 0 and h.rate_out_hz["hilo/r/b"] > 0
    received, published = c.totals()
    assert received == {"hilo/r/a": 31, "hilo/r/c": 1} and published == {"hilo/r/b": 10}
    h2 = c.health()  # nothing new since the last window: rates fall to zero, totals stay
    assert h2.received == 32 and h2.rate_in_hz["hilo/r/a"] == 0
    assert h2.published == 10 and h2.rate_out_hz["hilo/r/b"] == 0


def test_health_rates_are_counts_over_the_window(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(health.time, "monotonic", lambda: clock[0])
    c = Counters("svc")
    rx, tx = c.tally_in("hilo/r/a"), c.tally_out("hilo/r/b")
    for _ in range(30):
        rx.bump()
    for _ in range(10):
        tx.bump()
    clock[0] += 2.0
    h = c.health()
    assert h.rate_in_hz["hilo/r/a"] == pytest.approx(15.0) and h.rate_out_hz["hilo/r/b"] == pytest.approx(5.0)
    for _ in range(4):
        rx.bump()
    for _ in range(6):
        tx.bump()
    clock[0] += 0.5
    h = c.health()  # this window's counts only, over this window's span
    assert h.rate_in_hz["hilo/r/a"] == pytest.approx(8.0) and h.rate_out_hz["hilo/r/b"] == pytest.approx(12.0)
    assert (h.received, h.published, h.uptime_s) == (34, 16, pytest.approx(2.5))
