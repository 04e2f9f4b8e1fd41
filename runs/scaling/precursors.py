"""What comes right before a collapse: is the value loss spiking in the frames before the policy's entropy jumps?

.venv/bin/python runs/scaling/precursors.py RUN_DIR...

A jump is a log point whose entropy is JUMP above the lowest of the LOOKBACK frames before it, where that
lowest was below LOW (a near-deterministic policy suddenly undecided). For each jump it prints the value loss's
highest point in the WINDOW frames before the entropy started to rise, as a multiple of its median over the
BASELINE frames before that. The same ratio at every log point of every run is the base rate: how often a spike
that big comes with no jump after it.
"""

import sys
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

JUMP, LOW, LOOKBACK = 0.4, 0.6, 30_000
WINDOW, BASELINE, SPIKE = 15_000, 200_000, 4.0
FALL, AROUND = 150.0, 30_000  # a jump is a collapse when the episodes' mean fell this much across it


def series(run: Path) -> dict[str, np.ndarray]:
    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    out = {}
    for name, tag in (("entropy", "losses/entropy"), ("value", "losses/value_loss"), ("grad", "losses/grad_norm")):
        points = events.Scalars(tag)
        out["frames"] = np.array([p.step for p in points], float)
        out[name] = np.array([p.value for p in points], float)
    episodes = events.Scalars("charts/episodic_return")
    out["ep_frames"] = np.array([p.step for p in episodes], float)
    out["returns"] = np.array([p.value for p in episodes], float)
    return out


def fall(s: dict, start: float, end: float) -> float:
    """Mean training return in the AROUND frames before `start` minus that in the AROUND frames after `end`."""
    f, r = s["ep_frames"], s["returns"]
    before, after = r[(f >= start - AROUND) & (f < start)], r[(f > end) & (f <= end + AROUND)]
    return float(before.mean() - after.mean()) if len(before) and len(after) else float("nan")


def spike_ratio(s: dict, start: float) -> float:
    """Highest value loss in the WINDOW frames before `start`, over its median in the BASELINE before that."""
    f, v = s["frames"], s["value"]
    window = v[(f >= start - WINDOW) & (f < start)]
    base = v[(f >= start - WINDOW - BASELINE) & (f < start - WINDOW)]
    if len(window) == 0 or len(base) < 10:
        return float("nan")
    return float(window.max() / max(np.median(base), 1e-9))


def jumps(s: dict) -> list[int]:
    f, e = s["frames"], s["entropy"]
    found, last = [], -np.inf
    for i in range(len(f)):
        before = (f >= f[i] - LOOKBACK) & (f < f[i])
        if not before.any() or f[i] - last < 100_000:
            continue
        low = e[before].min()
        if low < LOW and e[i] - low > JUMP:
            found.append(i)
            last = f[i]
    return found


def main() -> int:
    ratios_all, rows = [], []
    for run in map(Path, sys.argv[1:]):
        s = series(run)
        ratios_all += [r for r in (spike_ratio(s, x) for x in s["frames"]) if np.isfinite(r)]
        for i in jumps(s):
            f, e = s["frames"], s["entropy"]
            before = np.nonzero((f >= f[i] - LOOKBACK) & (f < f[i]))[0]
            rise = before[np.argmin(e[before])]  # where the entropy was lowest: the jump starts after it
            near = (f >= f[rise] - WINDOW) & (f <= f[i])
            drop = fall(s, f[rise], f[i])
            rows.append((run.name, f[i], e[rise], e[i], spike_ratio(s, f[rise] + 1), s["grad"][near].max(), drop))
    print(
        f"{'run':<24} {'frame':>11} {'entropy':>13} {'value-loss spike':>17} {'max grad norm':>14} {'return fall':>12}"
    )
    for name, frame, e0, e1, ratio, grad, drop in rows:
        print(f"{name:<24} {frame:>11,.0f} {e0:>6.2f} → {e1:<4.2f} {ratio:>16.1f}x {grad:>14.1f} {drop:>12.0f}")
    base = np.array(ratios_all)
    for label, chosen in (("jumps", rows), ("jumps the returns fell across", [r for r in rows if r[6] >= FALL])):
        ratios = np.array([r[4] for r in chosen])
        ratios = ratios[np.isfinite(ratios)]
        print(
            f"{len(chosen)} {label}: a value-loss spike of {SPIKE:g}x or more in the {WINDOW:,} frames before "
            f"{np.sum(ratios >= SPIKE)} of the {len(ratios)} with a baseline ({np.mean(ratios >= SPIKE):.0%})"
        )
    print(f"at any log point of these runs: {np.mean(base >= SPIKE):.0%} of {len(base):,}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
