"""Listener lists: order, unsubscribe, and a broken listener that stops nobody."""

import logging

from app.observe import Listeners


def test_listeners_get_values_in_order_and_unsubscribe():
    seen = []
    listeners = Listeners("test")
    assert not listeners
    remove_a = listeners.add(lambda v: seen.append(("a", v)))
    listeners.add(lambda v: seen.append(("b", v)))
    listeners.notify(1)
    remove_a()
    remove_a()  # twice is harmless
    listeners.notify(2)
    assert seen == [("a", 1), ("b", 1), ("b", 2)]
    assert len(listeners) == 1


def test_a_broken_listener_is_logged_once_and_the_others_still_run(caplog):
    seen = []
    listeners = Listeners("test")

    def broken(value):
        raise RuntimeError("view crashed")

    listeners.add(broken)
    listeners.add(seen.append)
    with caplog.at_level(logging.ERROR, logger="app.observe"):
        listeners.notify(1)
        listeners.notify(2)
    assert seen == [1, 2]
    assert sum("failed" in r.getMessage() for r in caplog.records) == 1


def test_a_listener_may_unsubscribe_itself_while_notified():
    listeners = Listeners("test")
    calls = []

    def once(value):
        calls.append(value)
        remove()

    remove = listeners.add(once)
    listeners.notify(1)
    listeners.notify(2)
    assert calls == [1]
