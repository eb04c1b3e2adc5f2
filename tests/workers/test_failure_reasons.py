"""Why a run failed, as the worker reports it (``error`` events' ``reason``) and as the
coordinator acts on it: diverged fails for good; a full disk or no memory is retried."""

from __future__ import annotations

import errno

from c3dm.spec import SpecError
from c3dm.vocab import ErrorEvent
from service.dispatch import RETRYABLE
from workers.run import Diverged, error_code


def test_failure_reasons_and_what_the_coordinator_retries():
    cases = [(Diverged("training diverged: loss nan at epoch 3/10"), "diverged"),
             (OSError(errno.ENOSPC, "No space left on device"), "no_space"),
             (OSError(errno.EDQUOT, "Disk quota exceeded"), "no_space"),
             (MemoryError(), "out_of_memory"), (OSError(errno.EACCES, "denied"), "run_failed"),
             (ValueError("bad"), "run_failed"),
             (SpecError([{"path": "method", "message": "unknown method"}]), "invalid_spec")]
    for exc, reason in cases:
        assert error_code(exc) == reason, exc
        ErrorEvent.model_validate({"event": "error", "t": 1.0, "run": "k", "reason": reason,
                                   "message": str(exc)})  # the vocabulary's schema holds it
    assert not {"diverged", "run_failed", "invalid_spec"} & set(RETRYABLE)
    assert {"no_space", "out_of_memory"} <= set(RETRYABLE)
