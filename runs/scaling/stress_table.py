"""The collapse screen's runs (runs/scaling/stress.sh) side by side: did the reference policy keep driving?

.venv/bin/python runs/scaling/stress_table.py [runs/scaling/stress]

Per run: its envs per worker, --kl-limit, --kl-target, --critic-torso-scale, --conv-lr-scale and --sil-coef, the frames and updates it ran, the 10-episode moving average of
its first 10 episodes, the frame and the update (rank 0's count) at which that average first fell below 300
(the reference scores 885; below 300 it no longer finishes tracks), its lowest point, and the last 100
episodes' mean.
"""

import json
import sys
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this checkout's a3c, not the one pip installed
from a3c.tools.plot import episode_curve, moving_average

FELL = 300.0


def row(run: Path) -> str:
    cfg = json.loads((run / "config.json").read_text())["config"]
    frames, _, returns = episode_curve(run)
    ma = moving_average(returns, 10)
    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    points = events.Scalars("charts/updates")  # from the events: a run stopped hard has no summary.json
    below = np.nonzero(ma[9:] < FELL)[0]
    if len(below):
        at = frames[below[0] + 9]
        updates = np.interp(at, [p.step for p in points], [p.value for p in points])
        fell = f"{at:>9,.0f} {updates:>8,.0f}"
    else:
        fell = f"{'-':>9} {'-':>8}"
    return (
        f"{run.name:<22} {cfg['envs_per_worker']:>4} {cfg.get('kl_limit', 0.0):>7g} {cfg.get('kl_target', 0.0):>7g} {cfg.get('critic_torso_scale', 1.0):>7g} {cfg.get('conv_lr_scale', 1.0):>7g} {cfg.get('sil_coef', 0.0):>5g} {points[-1].step:>9,} "
        f"{points[-1].value:>8,.0f} {ma[min(9, len(ma) - 1)]:>7.0f} {fell} {ma[9:].min():>8.0f} "
        f"{np.mean(returns[-100:]):>8.1f}"
    )


def main() -> int:
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/scaling/stress")
    print(
        f"{'run':<22} {'envs':>4} {'kl lim':>7} {'kl tgt':>7} {'ct scl':>7} {'conv lr':>7} {'sil':>5} {'frames':>9} {'updates':>8} {'MA10 0':>7} "
        f"{'<300 at':>9} {'update':>8} {'MA10 min':>8} {'last 100':>8}"
    )
    for run in sorted(p for p in folder.iterdir() if p.is_dir()):
        print(row(run))
    return 0


if __name__ == "__main__":
    sys.exit(main())
