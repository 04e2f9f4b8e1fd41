"""The collapse finder behind `a3c.plot --dips`, on a made-up return curve whose dips are known."""

import numpy as np

from a3c.plot import dips


def test_dips_finds_each_fall_its_bottom_and_its_recovery():
    # 10-episode window: 100 for 50 episodes, a fall to 0 for 30, back to 100, then a fall that never recovers
    returns = np.array([100.0] * 50 + [0.0] * 30 + [100.0] * 40 + [-50.0] * 30)
    frames = np.arange(len(returns)) * 1000
    found = dips(frames, returns, window=10, depth=50)
    assert len(found) == 2
    (fell, bottom, back, deep), last = found
    assert fell == 55_000  # the 6th bad episode puts the mean of 10 at 40, 60 below the best
    assert bottom == 59_000 and deep == 100  # a window of only zeros
    assert back == 88_000  # the mean is back within 50 / 4 of 100 at nine good episodes out of ten
    assert last[2] is None and last[3] == 150
    assert dips(frames, np.full(len(returns), 7.0), window=10, depth=1) == []
