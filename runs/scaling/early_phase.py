"""Where many workers lose their frames: the first frames of each run, in bins (default 0.1 M up to 0.7 M).

.venv/bin/python runs/scaling/early_phase.py [--edges 0 0.1 0.2 ...] [--more] NAME=RUN_DIR...

For each bin it prints the mean of the log points' policy entropy (ln 4 = 1.386 is the uniform policy over the
four actions), of the episodes' raw returns that ended in it, and of self-imitation's share of the gradient
(`losses/sil_share`; "-" without it). --edges sets the bins' edges in millions of frames. --more adds the
episodes that ended in each bin, the share of them shorter than 250 frames (a quarter of the 1,000-frame
limit: ended early by --spin-frames or by leaving the playfield), their median length in frames, and the mean
policy lag, gradient norm, advantage RMS and value loss. Every events file in a run's folder is read, so
resumed runs are whole.
"""

import itertools
import sys
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

EDGES = np.arange(0, 700_001, 100_000)
TAGS = {
    "entropy": "losses/entropy",
    "return": "charts/episodic_return",
    "sil share": "losses/sil_share",
    "length": "charts/episodic_length",
    "lag": "policy/lag_mean",
    "grad norm": "losses/grad_norm",
    "adv rms": "losses/advantage_rms",
    "value loss": "losses/value_loss",
}
SHORT = 250
BASIC = (("entropy", "mean", "{:.3f}"), ("return", "mean", "{:.0f}"), ("sil share", "mean", "{:.2f}"))
MORE = (
    ("episodes", "length", "count", "{:.0f}"),
    (f"share shorter than {SHORT} frames", "length", "short", "{:.2f}"),
    ("median length", "length", "median", "{:.0f}"),
    ("lag", "lag", "mean", "{:.2f}"),
    ("grad norm", "grad norm", "mean", "{:.1f}"),
    ("adv rms", "adv rms", "mean", "{:.3f}"),
    ("value loss", "value loss", "mean", "{:.2f}"),
)
REDUCE = {
    "mean": np.mean,
    "count": len,
    "short": lambda x: np.mean(x < SHORT),
    "median": np.median,
}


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


def binned(steps: np.ndarray, values: np.ndarray, edges=EDGES, how: str = "mean") -> list[float | None]:
    means = []
    for lo, hi in itertools.pairwise(edges):
        inside = values[(steps >= lo) & (steps < hi)]
        means.append(float(REDUCE[how](inside)) if inside.size else None)
    return means


def main(argv: list[str]) -> int:
    more = "--more" in argv
    argv = [a for a in argv if a != "--more"]
    edges = EDGES
    if argv and argv[0] == "--edges":
        values = list(itertools.takewhile(lambda a: "=" not in a, argv[1:]))
        edges = np.array([float(v) * 1e6 for v in values])
        argv = argv[1 + len(values) :]
    runs = [arg.split("=", 1) for arg in argv]
    data = {name: series(Path(path)) for name, path in runs}
    head = " ".join(f"{lo / 1e6:.{2 if more else 1}f}-{hi / 1e6:.{2 if more else 1}f}M".rjust(10)
                    for lo, hi in itertools.pairwise(edges))  # fmt: skip
    width = max(len(name) for name, _ in runs)
    rows = [(q, q, how, fmt) for q, how, fmt in BASIC] + (list(MORE) if more else [])
    for title, quantity, how, fmt in rows:
        print(f"\n{title}\n{'run'.ljust(width)} {head}")
        for name, _ in runs:
            cells = binned(*data[name][quantity], edges, how)
            print(name.ljust(width), " ".join(("-" if c is None else fmt.format(c)).rjust(10) for c in cells))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
