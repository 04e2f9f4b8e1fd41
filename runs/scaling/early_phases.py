"""What a run's first 0.9 M frames looked like, window by window, from its committed tensorboard events.

python runs/scaling/early_phases.py RUN_DIR... [--edges 0 0.1 0.2 0.3 0.45 0.65 0.9]

Per window of frames: the episodes that ended in it, their mean return, the share shorter than 250 frames
(a quarter of the 1,000-frame limit: ended early by --spin-frames or by leaving the playfield), their median
length in frames, and the
window's mean of the training scalars that tell a policy's state apart: entropy, self-imitation's share of
the loss, policy lag, gradient norm, advantage RMS and value loss. Written to find why the reference's
options took 0.65 M frames to a moving average of 100 at 16 workers, against 0.17-0.25 M at 2.
"""

import argparse
import itertools
import math

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

TAGS = {
    "entropy": "losses/entropy",
    "sil share": "losses/sil_share",
    "lag": "policy/lag_mean",
    "grad norm": "losses/grad_norm",
    "adv rms": "losses/advantage_rms",
    "value loss": "losses/value_loss",
}
SHORT = 250


def scalars(acc: EventAccumulator, tag: str) -> np.ndarray:
    if tag not in acc.Tags()["scalars"]:
        return np.empty((0, 2))
    return np.array([(s.step, s.value) for s in acc.Scalars(tag)], dtype=np.float64)


def window_mean(series: np.ndarray, lo: float, hi: float) -> float:
    inside = series[(series[:, 0] >= lo) & (series[:, 0] < hi), 1]
    return float(inside.mean()) if inside.size else math.nan


def table(run_dir: str, edges: list[float]) -> str:
    acc = EventAccumulator(run_dir, size_guidance={"scalars": 0})  # every events file, resumes included
    acc.Reload()
    returns = scalars(acc, "charts/episodic_return")
    lengths = scalars(acc, "charts/episodic_length")
    series = {name: scalars(acc, tag) for name, tag in TAGS.items()}
    head = f"{'frames':>11} {'episodes':>8} {'return':>7} {'<' + str(SHORT):>5} {'median':>6} "
    lines = [run_dir, head + " ".join(f"{name:>10}" for name in TAGS)]
    for lo, hi in itertools.pairwise(edges):
        lo_f, hi_f = lo * 1e6, hi * 1e6
        ended = (returns[:, 0] >= lo_f) & (returns[:, 0] < hi_f)
        n = int(ended.sum())
        ret = returns[ended, 1].mean() if n else math.nan
        short = (lengths[ended, 1] < SHORT).mean() if n else math.nan
        median = np.median(lengths[ended, 1]) if n else math.nan
        row = f"{lo:.2f}-{hi:.2f} M {n:8d} {ret:7.1f} {short:5.2f} {median:6.0f} "
        lines.append(row + " ".join(f"{window_mean(s, lo_f, hi_f):10.3f}" for s in series.values()))
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders holding tensorboard events")
    parser.add_argument("--edges", nargs="+", type=float, default=[0, 0.1, 0.2, 0.3, 0.45, 0.65, 0.9])
    args = parser.parse_args()
    print("\n\n".join(table(run, args.edges) for run in args.runs))


if __name__ == "__main__":
    main()
