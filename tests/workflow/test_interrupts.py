"""What a signal does while a run is going (canfftune.workflow.interrupts), called directly:
the first raises, later ones only count, a deferred block finishes first, and the handler never
deadlocks on the state it guards (it runs between any two bytecodes of the main thread)."""

from __future__ import annotations

import signal

import pytest

from canfftune.errors import InterruptSignal
from canfftune.workflow import interrupts


def test_the_first_signal_raises_the_later_ones_count():
    with interrupts.handling():
        with pytest.raises(InterruptSignal) as err:
            interrupts._handler(signal.SIGTERM, None)
        assert err.value.signum == signal.SIGTERM
        interrupts._handler(signal.SIGINT, None)  # only counted
        assert interrupts.presses() == 2 and not interrupts.abandoned()
        interrupts._handler(signal.SIGINT, None)
        assert interrupts.abandoned()


def test_a_deferred_block_finishes_and_then_raises():
    done = []
    with interrupts.handling():
        with pytest.raises(InterruptSignal):
            with interrupts.deferred():
                interrupts._handler(signal.SIGINT, None)  # not now
                done.append("the block ran to its end")
    assert done == ["the block ran to its end"]


def test_a_rollback_block_does_not_raise_after_it():
    with interrupts.handling():
        with interrupts.deferred(then_raise=False):
            interrupts._handler(signal.SIGINT, None)
        interrupts._handler(signal.SIGINT, None)  # the run is stopping anyway: counted
        assert interrupts.presses() == 2


def test_after_settle_nothing_raises():
    with interrupts.handling():
        interrupts.settle()
        interrupts._handler(signal.SIGINT, None)
        assert interrupts.presses() == 1
    with interrupts.handling():  # a new command: raising again
        with pytest.raises(InterruptSignal):
            interrupts._handler(signal.SIGINT, None)


@pytest.mark.timeout(10)
def test_the_handler_never_deadlocks_on_its_own_lock():
    # a press while the main thread is inside interrupts' own bookkeeping (e.g. entering the
    # rollback's deferral) must not wait for a lock that thread holds
    with interrupts.handling():
        with interrupts._STATE.lock:
            with pytest.raises(InterruptSignal):
                interrupts._handler(signal.SIGINT, None)
            interrupts._handler(signal.SIGINT, None)
    assert interrupts.presses() == 2


def test_handlers_are_installed_and_restored():
    before = signal.getsignal(signal.SIGTERM)
    with interrupts.handling():
        assert signal.getsignal(signal.SIGTERM) is interrupts._handler
    assert signal.getsignal(signal.SIGTERM) is before
