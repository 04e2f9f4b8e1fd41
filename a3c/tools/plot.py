"""Learning-curve and score PNGs from a run's tensorboard events (needs the `plot` extra: matplotlib).

python -m a3c.tools.plot RUN_DIR [--out curve.png] [--eval eval.json --hist scores.png]
python -m a3c.tools.plot RUN_DIR --dips 200        # every collapse of the moving average deeper than 200
python -m a3c.tools.plot RUN_DIR --trace 3.45e6 3.68e6   # the losses, lag and returns at each log point in a span
python -m a3c.tools.plot RUN_A RUN_B ... --out compare.png [--at 500000 1000000]   # runs side by side, by frames
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def episode_curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(frames, seconds since the first event, return) of every training episode."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    if "charts/episodic_return" not in events.Tags()["scalars"]:
        raise ValueError(f"{run_dir}: no charts/episodic_return in its tensorboard events")
    points = events.Scalars("charts/episodic_return")
    # The first log point is closer to the start of training than the first finished episode.
    first = [events.Scalars("charts/fps")[0]] if "charts/fps" in events.Tags()["scalars"] else []
    start = min(p.wall_time for p in [*first, points[0]])
    frames = np.array([p.step for p in points], dtype=np.float64)
    seconds = np.array([p.wall_time for p in points]) - start
    return frames, seconds, np.array([p.value for p in points])


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    c = np.cumsum(np.insert(x, 0, 0.0))
    n = np.minimum(np.arange(1, len(x) + 1), window)
    return (c[1:] - c[np.arange(1, len(x) + 1) - n]) / n


def dips(
    frames: np.ndarray, returns: np.ndarray, window: int, depth: float
) -> list[tuple[int, int, int | None, float]]:
    """Each time the moving average fell more than `depth` below its running best (a full window only):
    (frame it fell past depth, frame of the bottom, frame it came back within depth/4 of that best or None,
    how deep it went)."""
    smooth = moving_average(returns, window)[window - 1 :]
    steps = frames[window - 1 :]
    drop = np.maximum.accumulate(smooth) - smooth
    found, i = [], 0
    while i < len(drop):
        if drop[i] <= depth:
            i += 1
            continue
        j = i
        while j < len(drop) and drop[j] > depth / 4:
            j += 1
        bottom = i + int(np.argmax(drop[i:j]))
        found.append((int(steps[i]), int(steps[bottom]), int(steps[j]) if j < len(drop) else None, float(drop[bottom])))
        i = j
    return found


TRACE_TAGS = (
    ("entropy", "losses/entropy", "{:7.2f}"),
    ("value loss", "losses/value_loss", "{:10.2f}"),
    ("policy loss", "losses/policy_loss", "{:11.3f}"),
    ("grad norm", "losses/grad_norm", "{:9.1f}"),
    ("adv RMS", "losses/advantage_rms", "{:7.2f}"),
    ("dormant", "model/dormant_units", "{:7.2f}"),
    ("ent coef", "losses/entropy_coef", "{:8.4f}"),
    ("anchor KL", "losses/anchor_kl", "{:9.4f}"),
    ("anchor w", "losses/anchor_weight", "{:8.3f}"),
    ("lag", "policy/lag_mean", "{:5.2f}"),
    ("lr", "charts/learning_rate", "{:8.2e}"),
)


def trace(run_dir: Path, start: float, end: float) -> str:
    """One line per log point between two frame counts: the update statistics logged there (means over the
    log interval) and the returns of the episodes that ended since the previous point."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    tags = events.Tags()["scalars"]
    columns = [
        (name, {e.step: e.value for e in events.Scalars(tag)}, fmt) for name, tag, fmt in TRACE_TAGS if tag in tags
    ]
    episodes = events.Scalars("charts/episodic_return") if "charts/episodic_return" in tags else []
    points = sorted(s for s in columns[0][1] if start <= s <= end) if columns else []
    lines = [f"{'frames':>11} " + " ".join(f"{name:>{len(fmt.format(0.0))}}" for name, _, fmt in columns) + "  returns"]
    previous = max((s for s in columns[0][1] if s < start), default=-1) if columns else -1
    for step in points:
        cells = " ".join(fmt.format(values[step]) if step in values else "-" for _, values, fmt in columns)
        rets = [round(e.value) for e in episodes if previous < e.step <= step]
        lines.append(f"{step:>11,} {cells}  {rets}")
        previous = step
    return "\n".join(lines)


def compare_table(
    curves: dict[str, tuple[np.ndarray, np.ndarray]], window: int, at: list[int], above: float | None = None
) -> list[dict]:
    """Per run: the moving average as it stood at each frame count in `at` (None before the run got there),
    the first frame at which a full window's average rose above `above` (None if it never did), and the mean of every episode return up to the frame count all runs reached (the area under the curve,
    which rewards learning early and staying up, where the moving average at one point is noisy)."""
    common = min(frames[-1] for frames, _ in curves.values())
    rows = []
    for name, (frames, returns) in curves.items():
        smooth = moving_average(returns, window)
        row = {"run": name, "episodes": len(returns), "frames": int(frames[-1]), "common_frames": int(common)}
        for frame in at:
            i = int(np.searchsorted(frames, frame, side="right")) - 1
            row[f"ma@{frame}"] = float(smooth[i]) if i >= 0 and frames[-1] >= frame else None
        if above is not None:
            full = np.nonzero(smooth[window - 1 :] > above)[0]
            row["first_above"] = int(frames[window - 1 + full[0]]) if len(full) else None
        row["mean_to_common"] = float(returns[frames <= common].mean())
        row["final_ma"] = float(smooth[-1])
        row["best_ma"] = float(smooth[window - 1 :].max()) if len(returns) >= window else None
        rows.append(row)
    return rows


def format_table(rows: list[dict], at: list[int], above: float | None = None) -> str:
    def cell(value, width):
        return f"{value:{width}.1f}" if value is not None else "-".rjust(width)

    head = [f"{'run':<24} {'episodes':>8} {'frames':>11}"] + [f"MA@{a:,}".rjust(13) for a in at]
    head += [f"mean to {rows[0]['common_frames']:,}".rjust(18), f"{'best MA':>8}", f"{'final MA':>8}"]
    if above is not None:
        head.append(f"first MA > {above:g}".rjust(16))
    lines = [" ".join(head)]
    for r in rows:
        line = [f"{r['run']:<24} {r['episodes']:>8,} {r['frames']:>11,}"] + [cell(r[f"ma@{a}"], 13) for a in at]
        line += [cell(r["mean_to_common"], 18), cell(r["best_ma"], 8), cell(r["final_ma"], 8)]
        if above is not None:
            line.append(f"{r['first_above']:,}".rjust(16) if r["first_above"] is not None else "-".rjust(16))
        lines.append(" ".join(line))
    return "\n".join(lines)


def plot_compare(curves: dict[str, tuple[np.ndarray, np.ndarray]], out: Path, window: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, (frames, returns) in curves.items():
        ax.plot(frames / 1e6, moving_average(returns, window), label=name)
    ax.axhline(-30, color="gray", ls=":", lw=1, label="random policy (about -30)")
    ax.set_xlabel("env frames (millions)")
    ax.set_ylabel(f"raw episode return, mean of last {window}")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=90)


def plot_curve(run_dir: Path, out: Path, window: int = 100) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames, seconds, returns = episode_curve(run_dir)
    smooth = moving_average(returns, window)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, x, label in ((axes[0], frames / 1e6, "env frames (millions)"), (axes[1], seconds / 3600, "hours")):
        ax.plot(x, returns, ".", ms=2, alpha=0.3, color="tab:blue", label="episode")
        ax.plot(x, smooth, color="tab:red", label=f"mean of last {window}")
        ax.axhline(-30, color="gray", ls=":", lw=1, label="random policy (about -30)")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("raw episode return")
    axes[0].legend(loc="upper left", fontsize=8)
    fig.suptitle(f"{run_dir.name}: {len(returns)} training episodes")
    fig.tight_layout()
    fig.savefig(out, dpi=90)


def plot_scores(eval_json: Path, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = json.loads(eval_json.read_text())
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(ev["returns"], bins=20, color="tab:blue")
    ax.set_xlabel("return")
    ax.set_ylabel("episodes")
    ax.set_title(f"{ev['episodes']} test episodes: {ev['mean']:.0f} ± {ev['std']:.0f}")
    fig.tight_layout()
    fig.savefig(out, dpi=90)


def picture_problem(option: str, path: Path | None) -> str:
    """'' for a picture name matplotlib can write (or none given), else the one-line reason: checked before any
    work, so a typo in the name is not found after the reading and the plotting."""
    if path is None:
        return ""
    from matplotlib.figure import Figure

    formats = Figure().canvas.get_supported_filetypes()
    if path.suffix.lstrip(".").lower() not in formats:
        return f"{option} {path}: not a picture name matplotlib can write (.png, .svg, .pdf, ...)"
    return ""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="a3c.tools.plot", description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path, nargs="+", help="one run, or several to compare")
    p.add_argument(
        "--out", type=Path, default=None,
        help="curve PNG (default RUN_DIR/curve.png; with several runs, compare.png here)",
    )  # fmt: skip
    p.add_argument(
        "--at", type=int, nargs="+", default=[], metavar="FRAMES",
        help="with several runs: also print each one's moving average at these frame counts",
    )  # fmt: skip
    p.add_argument(
        "--above", type=float, default=None, metavar="RETURN",
        help="with several runs: also print the first frame where each one's full-window average passed RETURN",
    )  # fmt: skip
    p.add_argument("--window", type=int, default=100, help="episodes in the moving average")
    p.add_argument("--eval", type=Path, default=None, help="an a3c.evaluate JSON to histogram")
    p.add_argument("--hist", type=Path, default=None, help="score histogram PNG (default next to --eval)")
    p.add_argument(
        "--dips", type=float, default=None, metavar="DEPTH",
        help="instead of plotting, list every fall of the moving average more than DEPTH below its best",
    )  # fmt: skip
    p.add_argument(
        "--trace", type=float, nargs=2, default=None, metavar=("FROM", "TO"),
        help="instead of plotting, print the losses, lag and returns at every log point between two frame counts",
    )  # fmt: skip
    args = p.parse_args(argv)
    if len(args.run_dir) > 1 and (args.dips is not None or args.eval or args.trace):
        p.error("--dips, --trace and --eval take one run")
    problem = picture_problem("--out", args.out) or picture_problem("--hist", args.hist)
    if problem:
        p.error(problem)
    try:
        if len(args.run_dir) > 1:
            curves = {}
            for run_dir in args.run_dir:
                frames, _, returns = episode_curve(run_dir)
                names = [d.name for d in args.run_dir]
                curves[run_dir.name if names.count(run_dir.name) == 1 else str(run_dir)] = (frames, returns)
            rows = compare_table(curves, args.window, args.at, args.above)
            print(format_table(rows, args.at, args.above))
            plot_compare(curves, args.out or Path("compare.png"), args.window)
            return 0
        run_dir = args.run_dir[0]
        if args.trace:
            print(trace(run_dir, *args.trace))
            return 0
        if args.dips is not None:
            frames, _, returns = episode_curve(run_dir)
            print(f"{'fell past':>12} {'bottom':>12} {'back at':>12} {'depth':>7}")
            for fell, bottom, back, deep in dips(frames, returns, args.window, args.dips):
                print(f"{fell:>12,} {bottom:>12,} {'-' if back is None else f'{back:,}':>12} {deep:7.1f}")
            return 0
        plot_curve(run_dir, args.out or run_dir / "curve.png", args.window)
        if args.eval:
            plot_scores(args.eval, args.hist or args.eval.with_suffix(".png"))
    except (ValueError, OSError, KeyError) as e:
        print(f"a3c.tools.plot: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
