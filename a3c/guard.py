"""Best tracking and the reward-collapse guard: what to do with each new moving average of training returns.

The guard decides and does no I/O: rank 0 writes best.pt when it says BEST and reloads it when it says
ROLL_BACK, and tells it what happened (`saved_best`, `rolled_back`, `cannot_roll_back`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

BEST, ROLL_BACK = "best", "roll back"
# A fresh run takes a best from this many episodes, so that a short run still gets a best.pt.
FIRST_BEST_EPISODES = 10


@dataclass
class Guard:
    window: int
    """episodes in the moving average (--return-window)"""
    drop: float
    """roll back when a full window averages this far below the best; 0 = never (--collapse-drop)"""
    max_rollbacks: int
    """returns to one best.pt before the guard leaves it alone until a new best (--max-rollbacks)"""
    best_return: float = -float("inf")
    """the best moving average so far, the one best.pt holds"""
    rollbacks: int = 0
    """rollbacks in the whole run"""
    rollbacks_to_best: int = 0
    """rollbacks to the current best.pt"""
    have_best: bool = False
    """a best.pt has been written, so there is something to roll back to"""

    CHECKPOINTED = ("best_return", "rollbacks", "rollbacks_to_best")

    def judge(self, mean: float, episodes: int) -> str | None:
        """BEST, ROLL_BACK or None for a moving average `mean` over the last `episodes` returns.

        After a rollback has emptied the window a best needs a full one: a 10-episode mean is noisy enough
        (about ±60 for a good policy) that its peaks set a best the full window cannot match, and the guard
        would then fire on noise. It fires only on a full window, and gives up on a best.pt after
        max_rollbacks returns to it, so it can never loop on one rollback.
        """
        needed = self.window if self.rollbacks else min(FIRST_BEST_EPISODES, self.window)
        if episodes >= needed and mean > self.best_return:
            self.best_return, self.rollbacks_to_best = mean, 0
            return BEST
        if (
            self.drop > 0
            and episodes == self.window
            and mean < self.best_return - self.drop
            and self.rollbacks_to_best < self.max_rollbacks
            and self.have_best
        ):
            return ROLL_BACK
        return None

    def saved_best(self, written: bool) -> None:
        self.have_best = self.have_best or written

    def rolled_back(self) -> None:
        self.rollbacks += 1
        self.rollbacks_to_best += 1

    def cannot_roll_back(self) -> None:
        """best.pt would not load: leave it alone until there is a new one."""
        self.rollbacks_to_best = self.max_rollbacks

    def state(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k in self.CHECKPOINTED}

    def restore(self, state: dict, have_best: bool) -> None:
        self.best_return = float(state.get("best_return", -float("inf")))
        self.rollbacks = int(state.get("rollbacks", 0))
        self.rollbacks_to_best = int(state.get("rollbacks_to_best", 0))
        self.have_best = have_best
