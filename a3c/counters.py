"""What rank 0 counts over a run, under one name each in the checkpoint and summary.json.

Every counter here is checkpointed and restored on resume, and those in TAGS are also tensorboard scalars, so
a counter added here cannot be left out of one of them.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields


@dataclass
class Counters:
    frames: int = 0
    """env frames trained on (every worker's, over every segment of a resumed run)"""
    updates: int = 0
    """the parameter version, which every message's header carries: optimizer steps, plus one per rollback (a
    version never goes back); `updates` everywhere, from this field to the console and tensorboard"""
    episodes: int = 0
    """training episodes finished"""
    rejected_gradients: int = 0
    """non-finite gradients dropped"""
    stale_gradients_dropped: int = 0
    """gradients dropped because they were computed on parameters a rollback replaced"""
    lag_dropped: int = 0
    """gradients dropped by --max-lag"""
    lag_scaled: int = 0
    """gradients applied with a smaller step by --lag-scaling inverse"""
    merged_gradients: int = 0
    """--mode merge: gradients applied inside another one's step, averaged with it"""
    delay_compensated: int = 0
    """gradients corrected towards the current weights by --delay-compensation"""
    parameter_requests: int = 0
    """--gradient-at latest: requests for the current parameters answered (one per gradient)"""
    env_restarts: int = 0
    """worker envs rebuilt after an exception"""
    checkpoint_failures: int = 0
    """checkpoint writes that failed (the previous file was kept)"""
    rollback_version: int = 0
    """the version of the last rollback: gradients computed on older parameters are dropped"""
    trained_seconds: float = 0.0
    """wall-clock seconds of training, over every segment of a resumed run"""

    def state(self) -> dict:
        return asdict(self)

    @classmethod
    def restore(cls, state: dict) -> Counters:
        """From a checkpoint; a counter it predates starts at 0."""
        kinds = {f.name: float if f.type == "float" else int for f in fields(cls)}
        return cls(**{name: kind(state.get(name, 0)) for name, kind in kinds.items()})


TAGS = {
    "rejected_gradients": "health/rejected_gradients",
    "stale_gradients_dropped": "health/stale_gradients_dropped",
    "env_restarts": "health/env_restarts",
    "checkpoint_failures": "health/checkpoint_failures",
    "lag_dropped": "policy/lag_dropped",
    "lag_scaled": "policy/lag_scaled",
    "delay_compensated": "policy/delay_compensated",
    "merged_gradients": "policy/merged_gradients",
    "parameter_requests": "policy/parameter_requests",
}


class PhaseClock:
    """Rank 0's CPU seconds in each named phase of its work. A phase entered inside another is charged to
    itself alone: best.pt written while a gradient is accounted for counts as "best_checkpoint", not as
    "account". Not checkpointed: summary.json reports each segment's."""

    def __init__(self, clock=time.process_time):
        self.clock = clock
        self.seconds: dict[str, float] = defaultdict(float)
        self.stack: list[str] = []
        self.since = 0.0

    @contextmanager
    def __call__(self, name: str):
        now = self.clock()
        if self.stack:
            self.seconds[self.stack[-1]] += now - self.since
        self.stack.append(name)
        self.since = now
        try:
            yield
        finally:
            now = self.clock()
            self.seconds[self.stack.pop()] += now - self.since
            self.since = now
