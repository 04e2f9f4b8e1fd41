"""The best-tracking and collapse-guard rules, fed made-up moving averages (no MPI, no files)."""

from a3c.guard import BEST, ROLL_BACK, Guard


def guard(**kw) -> Guard:
    return Guard(**{"window": 20, "drop": 50.0, "max_rollbacks": 2, **kw})


def test_a_fresh_run_takes_a_best_from_ten_episodes():
    g = guard()
    assert g.judge(100.0, 9) is None  # 9 episodes are not yet a best
    assert g.judge(100.0, 10) == BEST and g.best_return == 100.0
    assert g.judge(99.0, 11) is None  # lower: neither a best nor a collapse
    assert g.judge(101.0, 12) == BEST and g.best_return == 101.0


def test_it_rolls_back_only_on_a_full_window_that_fell_by_the_drop():
    g = guard()
    assert g.judge(100.0, 10) == BEST
    g.saved_best(True)
    assert g.judge(0.0, 19) is None  # 100 below, but the window is not full
    assert g.judge(50.0, 20) is None  # exactly 50 below: not more than the drop
    assert g.judge(49.0, 20) == ROLL_BACK


def test_after_a_rollback_a_new_best_needs_a_full_window():
    """A 10-episode mean is too noisy to set a best that the full window will be judged against."""
    g = guard()
    g.judge(100.0, 10)
    g.saved_best(True)
    assert g.judge(0.0, 20) == ROLL_BACK
    g.rolled_back()
    assert g.judge(400.0, 19) is None and g.best_return == 100.0
    assert g.judge(400.0, 20) == BEST and g.best_return == 400.0


def test_it_leaves_a_best_alone_after_max_rollbacks_returns_to_it_until_a_new_best():
    g = guard(max_rollbacks=2)
    g.judge(100.0, 10)
    g.saved_best(True)
    for _ in range(2):
        assert g.judge(0.0, 20) == ROLL_BACK
        g.rolled_back()
    assert g.judge(0.0, 20) is None  # the third return to the same best.pt is refused
    assert (g.rollbacks, g.rollbacks_to_best) == (2, 2)
    assert g.judge(120.0, 20) == BEST and g.rollbacks_to_best == 0
    assert g.judge(0.0, 20) == ROLL_BACK  # a new best.pt gets its own rollbacks


def test_no_rollback_without_a_best_checkpoint_or_with_the_guard_off():
    unsaved = guard()
    unsaved.judge(100.0, 10)
    unsaved.saved_best(False)  # the write failed: nothing to go back to
    assert unsaved.judge(0.0, 20) is None
    off = guard(drop=0.0)
    off.judge(100.0, 10)
    off.saved_best(True)
    assert off.judge(-1000.0, 20) is None


def test_a_best_that_will_not_load_is_left_alone():
    g = guard()
    g.judge(100.0, 10)
    g.saved_best(True)
    g.cannot_roll_back()
    assert g.judge(0.0, 20) is None


def test_the_checkpointed_part_round_trips():
    g = guard()
    g.judge(100.0, 10)
    g.saved_best(True)
    g.judge(0.0, 20)
    g.rolled_back()
    restored = guard()
    restored.restore(g.state(), have_best=True)
    assert (restored.best_return, restored.rollbacks, restored.rollbacks_to_best) == (100.0, 1, 1)
    assert restored.judge(0.0, 20) == ROLL_BACK
