"""Helpers several test modules share."""

import contextlib
import signal


@contextlib.contextmanager
def within(seconds):
    """Fail if the block takes longer than ``seconds`` (a hang becomes an error, not a stuck CI)."""
    def expired(_sig, _frame):
        raise TimeoutError(f"did not end within {seconds} s")
    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
