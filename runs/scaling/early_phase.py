"""Where many workers lose their frames: the first 0.6 M frames of each run, in bins of 0.1 M.

.venv/bin/python runs/scaling/early_phase.py NAME=RUN_DIR...

For each bin it prints the mean of the log points' policy entropy (ln 4 = 1.386 is the uniform policy over the
four actions), of the episodes' raw returns that ended in it, and of self-imitation's share of the gradient
(`losses/sil_share`; "-" without it). Every events file in a run's folder is read, so resumed runs are whole.
"""

import itertools
import sys
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

EDGES = np.arange(0, 700_001, 100_000)
TAGS = {"entropy": "losses/entropy", "return": "charts/episodic_return", "sil share": "losses/sil_share"}


def series(run: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out: dict[str, list] = {name: [] for name in TAGS}
    for events_file in sorted(run.glob("events.out.tfevents.*")):
        events = EventAccumulator(str(events_file), size_guidance={"scalars": 0})
        events.Reload()
        tags = events.Tags()["scalars"]
        for name, tag in TAGS.items():
            if tag in tags:
                out[name] += [(p.step, p.value) for p in events.Scalars(tag)]
    return {name: (np.array([s for s, _ in v], float), np.array([x for _, x in v], float)) for name, v in out.items()}


def binned(steps: np.ndarray, values: np.ndarray) -> list[float | None]:
    means = []
    for lo, hi in itertools.pairwise(EDGES):
        inside = values[(steps >= lo) & (steps < hi)]
        means.append(float(inside.mean()) if inside.size else None)
    return means


def main(argv: list[str]) -> int:
    runs = [arg.split("=", 1) for arg in argv]
    data = {name: series(Path(path)) for name, path in runs}
    head = " ".join(f"{lo / 1e6:.1f}-{hi / 1e6:.1f}M".rjust(10) for lo, hi in itertools.pairwise(EDGES))
    width = max(len(name) for name, _ in runs)
    for quantity, fmt in (("entropy", "{:.3f}"), ("return", "{:.0f}"), ("sil share", "{:.2f}")):
        print(f"\n{quantity}\n{'run'.ljust(width)} {head}")
        for name, _ in runs:
            cells = binned(*data[name][quantity])
            print(name.ljust(width), " ".join(("-" if c is None else fmt.format(c)).rjust(10) for c in cells))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
