"""`Latest`, the newest-sample holder behind the remote devices, on a stand-in session: it
decodes in the reader's thread (never in the callback), skips what does not decode and keeps
the last good value, and waits for a newer good sample."""

from __future__ import annotations

import threading
from types import SimpleNamespace

from drivers import wire
from service.remote_devices import Latest


class FakeSession:
    def __init__(self) -> None:
        self.callbacks = []

    def declare_subscriber(self, key, callback):
        self.callbacks.append(callback)
        return SimpleNamespace(undeclare=lambda: None)

    def publish(self, data: bytes) -> None:
        sample = SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: data))
        for cb in self.callbacks:
            cb(sample)


def decoder(log: list):
    def decode(data: bytes) -> int:
        log.append(threading.current_thread().name)
        if not data.isdigit():
            raise wire.WireError(f"not a number: {data!r}")
        return int(data)

    return decode


def test_it_decodes_on_demand_in_the_readers_thread_and_skips_bad_samples() -> None:
    session, log = FakeSession(), []
    latest = Latest(session, "k", decoder(log))
    assert latest.get() == (None, 0)
    t = threading.Thread(target=lambda: [session.publish(b) for b in (b"1", b"2")], name="zenoh")
    t.start()
    t.join()
    assert log == []  # nothing decoded in the callbacks
    assert latest.get() == (2, 1)  # only the newest was decoded
    assert log == [threading.current_thread().name]
    session.publish(b"garbage")
    assert latest.get() == (2, 1) and latest.bad == 1  # the last good value stays
    assert latest.get() == (2, 1) and latest.bad == 1  # and the bad one is not retried
    session.publish(b"3")
    assert latest.get() == (3, 2)


def test_wait_newer_waits_past_a_bad_sample_for_a_good_one() -> None:
    session = FakeSession()
    latest = Latest(session, "k", decoder([]))
    session.publish(b"1")
    _, n = latest.get()

    def later() -> None:
        session.publish(b"bad")
        session.publish(b"5")

    timer = threading.Timer(0.05, later)
    timer.start()
    try:
        assert latest.wait_newer(n, 10.0) == (5, n + 1)
    finally:
        timer.join()
    assert latest.wait_newer(n + 1, 0.05) == (None, n + 1)  # nothing newer: times out
