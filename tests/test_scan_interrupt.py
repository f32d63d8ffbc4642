"""Ctrl-C during a scan is a request honoured at safe points, never lost."""

import os
import signal

import pytest

from labstand.scan.interrupt import checkpoint, deferred_ctrl_c, stop_requested


@pytest.mark.skipif(os.name != "posix", reason="needs os.kill with SIGINT")
def test_first_ctrl_c_is_deferred_to_the_next_checkpoint_and_the_second_is_immediate():
    with deferred_ctrl_c():
        checkpoint()  # nothing pressed: no effect
        os.kill(os.getpid(), signal.SIGINT)
        assert stop_requested()
        with pytest.raises(KeyboardInterrupt):
            checkpoint()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)  # second press: at once
    assert not stop_requested()  # cleared on leaving: nothing leaks into the next run
    checkpoint()


def test_a_request_swallowed_by_a_callback_is_still_honoured():
    # what CI saw: the interrupt raised inside a weakref callback is "ignored"; the flag survives it
    import weakref

    class Thing:
        pass

    with deferred_ctrl_c():
        thing = Thing()
        weakref.finalize(thing, lambda: signal.raise_signal(signal.SIGINT))
        del thing  # the handler runs inside the finalizer
        with pytest.raises(KeyboardInterrupt):
            checkpoint()
