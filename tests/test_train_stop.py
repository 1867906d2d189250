import os
import signal

import pytest

from pano3d.train.stop import StopRequest, TrainingStopped

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals")


def test_first_signal_sets_flag_second_sigint_interrupts():
    before = signal.getsignal(signal.SIGTERM)
    with StopRequest() as stop:
        assert not stop.requested
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.requested and stop.signal_name == "SIGTERM"
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGTERM) is before


def test_stopped_message_says_how_to_continue():
    message = str(TrainingStopped(42, "SIGTERM"))
    assert "step 42" in message and "--resume" in message
