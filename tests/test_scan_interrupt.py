"""Ctrl-C during a scan is a request honoured at safe points, never lost."""

import os
import signal

import pytest

from labstand.scan.interrupt import StopRequested, checkpoint, deferred_ctrl_c, hold_stop_signals, stop_requested


@pytest.mark.skipif(os.name != "posix", reason="needs os.kill with SIGINT")
def test_first_ctrl_c_is_deferred_to_the_next_checkpoint_and_the_second_is_immediate():
    with deferred_ctrl_c():
        checkpoint()  # nothing pressed: no effect
        os.kill(os.getpid(), signal.SIGINT)
        assert stop_requested()
        with pytest.raises(KeyboardInterrupt):
            checkpoint()
    assert not stop_requested()  # cleared on leaving: nothing leaks into the next run
    checkpoint()
    with deferred_ctrl_c():
        os.kill(os.getpid(), signal.SIGINT)
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)  # second press before the checkpoint: at once


@pytest.mark.skipif(os.name != "posix", reason="needs os.kill")
@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_once_a_stop_is_raised_further_signals_cannot_cut_the_handling_short(name):
    # issue 11, finding 13: a second Ctrl-C within milliseconds interrupted the safe state and the journal
    with deferred_ctrl_c():
        os.kill(os.getpid(), getattr(signal, name))           # SIGTERM and SIGHUP are requests like Ctrl-C
        with pytest.raises(StopRequested) as info:
            checkpoint()
        assert info.value.cause == name.lower() and isinstance(info.value, KeyboardInterrupt)
        os.kill(os.getpid(), signal.SIGINT)                    # pressed while the drive is made safe:
        os.kill(os.getpid(), getattr(signal, name))            # logged, nothing raised
    with deferred_ctrl_c():
        hold_stop_signals()                                    # a fault is being handled: the same
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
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
