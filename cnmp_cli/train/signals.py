"""Ctrl-C and SIGTERM during training: a flag the loop checks between steps, and the exception that
reports where the run stopped."""

from __future__ import annotations

import signal
import threading
from pathlib import Path


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped training at a step boundary; ``last`` holds that step. ``exit_code`` is
    128 + the signal's number (130 for SIGINT, 143 for SIGTERM)."""

    def __init__(self, run_dir: Path, step: int, signum: int = signal.SIGINT) -> None:
        super().__init__(f"interrupted at step {step}; continue with: cnmp train trainer.resume={run_dir}")
        self.run_dir, self.step, self.exit_code = run_dir, step, 128 + int(signum)


class StopRequest:
    """Turns SIGINT/SIGTERM into a flag the loop checks between steps, so no step is cut in half."""

    requested = False
    signum = signal.SIGINT

    def __enter__(self) -> StopRequest:
        self._previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._request)
        return self

    def _request(self, signum, frame) -> None:
        self.requested, self.signum = True, signum

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
