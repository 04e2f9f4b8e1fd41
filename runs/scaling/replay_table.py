"""The replays in runs/scaling/replay/ side by side: did the policy fall, and did its units die?

.venv/bin/python runs/scaling/replay_table.py [runs/scaling/replay]

Per replay: the 10-episode moving average at the start and its lowest point, how many frames into the replay
it first fell below 0 (a collapse: the random policy's level), the share of episodes at -80 or
below (the car standing still), and the dormant-unit fraction (model/dormant_units) at its second measurable
point and at its highest.
"""

import sys
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this checkout's a3c, not the one pip installed
from a3c.tools.plot import episode_curve, moving_average


def row(run: Path) -> str:
    frames, _, returns = episode_curve(run)
    ma = moving_average(returns, 10)
    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    dormant = [p.value for p in events.Scalars("model/dormant_units") if p.value > 0]
    # the first point averages workers that had and had not yet seen a full window
    first, peak = (dormant[min(1, len(dormant) - 1)], max(dormant)) if dormant else (float("nan"), float("nan"))
    low = int(np.argmin(ma[9:])) + 9 if len(ma) > 9 else 0
    below = np.nonzero(ma[9:] < 0)[0]
    fell = f"{frames[below[0] + 9] - frames[0]:>9,.0f}" if len(below) else f"{'-':>9}"
    return (
        f"{run.name:<22} {frames[-1] - frames[0]:>9,.0f} {len(returns):>5} {ma[min(9, len(ma) - 1)]:>8.0f} "
        f"{ma[low]:>8.0f} {frames[low]:>11,.0f} {fell} {np.mean(returns <= -80):>7.0%} {first:>7.2f} {peak:>7.2f}"
    )


def main() -> int:
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/scaling/replay")
    print(
        f"{'replay':<22} {'frames':>9} {'eps':>5} {'MA10 0':>8} {'MA10 min':>8} {'at frame':>11} {'below 0':>9} {'<=-80':>7} "
        f"{'dorm 0':>7} {'dorm max':>7}"
    )
    for run in sorted(p for p in folder.iterdir() if p.is_dir()):
        try:
            print(row(run))
        except ValueError as e:  # a replay that has not finished an episode yet
            print(f"{run.name:<22} {e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
