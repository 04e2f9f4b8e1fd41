"""Data efficiency against the worker count, from the runs under one folder and any named with --run.

    python -m a3c.tools.efficiency runs/scaling --targets 300 500 800 --drop-after 700 --out runs/scaling/efficiency.png

Run folders are named w<W>-<variant>-seed<S>. For each run: the frames at which a full window's moving average
first reached each target, the largest fall of the moving average below its running best once it had first
reached --drop-after (the collapse measure: "never more than 150 below its best"), and its score if an
a3c.evaluate JSON sits in the folder: eval.json (the run's final one), or else the latest eval-<X>M.json, an
evaluation at X M frames, shown with its X. Then, per variant and target, the data efficiency
E(W) = (frames 2 workers need, mean over their seeds) / (frames W workers need, mean over their seeds).

A run started with --init-from is charged what its starting network cost: the frames recorded in its
config.json's init_from (those of the pretraining, the expert's included, or of the run it came from) are added
to every frame count, so that frames to a target compare with a run from scratch. --minutes adds the
wall-clock to each target: seconds since the run's first log point, plus the init_from's trained_seconds (the
pretraining's, which includes driving the expert). A run resumed after a stop counts the time it lay stopped.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

from a3c.tools.plot import episode_curve, moving_average, picture_problem

NAME = re.compile(r"^w(\d+)-(.+)-seed(\d+)$")
EVAL_AT = re.compile(r"eval-(\d+(?:\.\d+)?)M\.json")  # an evaluation at X M frames, mid-budget or at the end


def first_reached(returns: np.ndarray, window: int, target: float) -> int | None:
    """The index of the episode at which a full window's mean first reached `target`, or None."""
    full = moving_average(returns, window)[window - 1 :]
    hit = np.nonzero(full >= target)[0]
    return window - 1 + int(hit[0]) if len(hit) else None


def drop_after(returns: np.ndarray, window: int, level: float) -> float | None:
    """After a full window's mean first reached `level`: the deepest fall below its best so far, or None if it
    never got there."""
    full = moving_average(returns, window)[window - 1 :]
    hit = np.nonzero(full >= level)[0]
    if not len(hit):
        return None
    rest = full[hit[0] :]
    return float((np.maximum.accumulate(rest) - rest).max())


def init_cost(run_dir: Path) -> tuple[int, float]:
    """The frames and seconds the run's starting network was trained for (config.json's init_from), 0 and 0
    from scratch."""
    path = run_dir / "config.json"
    init = json.loads(path.read_text()).get("init_from", {}) if path.exists() else {}
    return int(init.get("frames", 0)), float(init.get("trained_seconds", 0.0))


def run_row(run_dir: Path, targets: list[float], window: int, level: float, name: str = "") -> dict | None:
    """The row of one run, named by its folder or by `name`; None if the name is not w<W>-<variant>-seed<S>."""
    name = name or run_dir.name
    match = NAME.match(name)
    if not match:
        return None
    if not run_dir.is_dir():
        raise ValueError(f"{run_dir}: no such run folder")
    frames, seconds, returns = episode_curve(run_dir)
    charged, charged_seconds = init_cost(run_dir)
    frames = frames + charged
    reached = {f"{t:g}": first_reached(returns, window, t) for t in targets}
    row = {
        "run": name,
        "workers": int(match.group(1)),
        "variant": match.group(2),
        "seed": int(match.group(3)),
        "frames": int(frames[-1]),
        "init_frames": charged,
        "init_seconds": charged_seconds,
        "to": {t: None if i is None else int(frames[i]) for t, i in reached.items()},
        "minutes_to": {t: None if i is None else (seconds[i] + charged_seconds) / 60 for t, i in reached.items()},
        "drop_after": drop_after(returns, window, level),
        "final_ma": float(moving_average(returns, window)[-1]),
        "score": None,
    }
    row["score"] = score(run_dir)
    return row


def score(run_dir: Path) -> str | None:
    """The run's evaluation as 'mean ± std': eval.json's, or the latest eval-<X>M.json's followed by 'at X M'."""
    final = run_dir / "eval.json"
    if final.exists():
        ev = json.loads(final.read_text())
        return f"{ev['mean']:.1f} ± {ev['std']:.1f}"
    at = [(float(m.group(1)), p) for p in run_dir.glob("eval-*M.json") if (m := EVAL_AT.fullmatch(p.name))]
    if not at:
        return None
    millions, path = max(at)
    ev = json.loads(path.read_text())
    return f"{ev['mean']:.1f} ± {ev['std']:.1f} at {millions:g} M"


def mean_frames(rows: list[dict], variant: str, target: str) -> dict:
    """{W: (mean frames to the target over the seeds that reached it, those seeds, seeds)} of one variant."""
    own = [r for r in rows if r["variant"] == variant]
    means = {}
    for w in sorted({r["workers"] for r in own}):
        runs = [r["to"][target] for r in own if r["workers"] == w]
        reached = [f for f in runs if f is not None]
        if reached:
            means[w] = (float(np.mean(reached)), len(reached), len(runs))
    return means


def efficiency(rows: list[dict], targets: list[float], baseline: str | None = None) -> dict:
    """{variant: {target: {W: (E(W), seeds that reached the target, seeds)}}}, from the mean frames to each
    target over the seeds of a (variant, W) that reached it. A run that stopped before a target cannot say
    when it would have got there, so the count of seeds behind each mean is part of the answer. E(W) divides
    the 2-worker mean of the variant itself, or with `baseline` that variant's: how a variant at W workers
    compares with the recipe it would replace at 2. Then the entry for W = 2 is the baseline's own."""
    table: dict = {}
    for variant in sorted({r["variant"] for r in rows}):
        for t in (f"{t:g}" for t in targets):
            means = mean_frames(rows, variant, t)
            if baseline:
                means.pop(2, None)
                base = mean_frames(rows, baseline, t).get(2)
                if base:
                    means[2] = base
            if 2 in means:
                base_frames = means[2][0]
                table.setdefault(variant, {})[t] = {w: (base_frames / f, k, n) for w, (f, k, n) in means.items()}
    return table


def describe(workers: int, by_workers: dict, baseline: str | None = None) -> str:
    e, k, n = by_workers[workers]
    two = f"{baseline} at 2 workers" if baseline else "2 workers"
    return f"E({workers}) {e:.2f} ({k} of {n} seeds; {two}: {by_workers[2][1]} of {by_workers[2][2]})"


def format_rows(rows: list[dict], targets: list[float], level: float, minutes: bool = False) -> str:
    head = f"{'run':<32} {'frames':>10}" + "".join(f" {'to ' + format(t, 'g'):>10}" for t in targets)
    if minutes:
        head += "".join(f" {'min to ' + format(t, 'g'):>10}" for t in targets)
    head += f" {'drop after ' + format(level, 'g'):>15} {'final MA':>8}  score"
    lines = [head]
    for r in rows:
        line = f"{r['run']:<32} {r['frames']:>10,}"
        line += "".join(f" {r['to'][f'{t:g}']:>10,}" if r["to"][f"{t:g}"] else f" {'-':>10}" for t in targets)
        if minutes:
            cells = (r["minutes_to"][f"{t:g}"] for t in targets)
            line += "".join(f" {'-':>10}" if m is None else f" {m:>10.1f}" for m in cells)
        line += f" {r['drop_after']:>15.1f}" if r["drop_after"] is not None else f" {'-':>15}"
        lines.append(line + f" {r['final_ma']:>8.1f}  {r['score'] or '-'}")
    return "\n".join(lines)


def plot(rows: list[dict], targets: list[float], out: Path, variants: list[str] | None = None, labels=None) -> list:
    """Frames to each target against W, a line through each variant's means; a run that stopped before a
    target is a hollow triangle at the frames it had, the least it would have needed. labels: {variant: legend
    text} where the variant's name would not say what it is. Returns the legend's texts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(targets), figsize=(4 * len(targets), 3.8), squeeze=False)
    variants = variants or sorted({r["variant"] for r in rows})
    colors = plt.get_cmap("tab20" if len(variants) > 10 else "tab10")
    for ax, t in zip(axes[0], targets):
        key = f"{t:g}"
        for i, variant in enumerate(variants):
            own = [r for r in rows if r["variant"] == variant]
            reached = [r for r in own if r["to"][key] is not None]
            color = colors(i)
            if reached:
                ws = sorted({r["workers"] for r in reached})
                ax.plot(ws, [np.mean([r["to"][key] for r in reached if r["workers"] == w]) / 1e6 for w in ws], "-o",
                        color=color)  # fmt: skip
                ax.plot([r["workers"] for r in reached], [r["to"][key] / 1e6 for r in reached], ".", color="gray", ms=4)
            short = [r for r in own if r["to"][key] is None]
            ax.plot([r["workers"] for r in short], [r["frames"] / 1e6 for r in short], "^", mfc="none", color=color)
        ax.set_title(f"moving average {t:g}")
        ax.set_xlabel("workers")
        ax.set_xscale("log", base=2)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("frames to reach it (millions)")
    labels = labels or {}
    handles = [plt.Line2D([], [], color=colors(i), marker="o", label=labels.get(v, v)) for i, v in enumerate(variants)]
    handles.append(plt.Line2D([], [], color="gray", marker="^", mfc="none", ls="", label="stopped before it"))
    fig.legend(handles=handles, fontsize=7, loc="lower center", ncol=len(handles), frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))  # the legend below the panels, clear of their points
    fig.savefig(out, dpi=90)
    return [h.get_label() for h in handles]


def print_efficiency(table: dict, baseline: str | None = None) -> None:
    """One line a variant that has runs at W > 2 for some target (the baseline itself left out)."""
    for variant, by_target in table.items():
        if variant == baseline:
            continue
        cells = [
            f"MA {t}: " + ", ".join(describe(w, es, baseline) for w in sorted(es) if w != 2)
            for t, es in by_target.items()
            if len(es) > 1
        ]
        if cells:
            print(f"{variant}: " + "; ".join(cells))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="a3c.tools.efficiency", description=__doc__.split("\n\n")[0])
    p.add_argument("folder", type=Path, nargs="?", help="a folder of run folders named w<W>-<variant>-seed<S>")
    p.add_argument(
        "--run", action="append", default=[], metavar="NAME=PATH",
        help="also a run kept elsewhere, under a w<W>-<variant>-seed<S> name (repeatable)",
    )  # fmt: skip
    p.add_argument("--targets", type=float, nargs="+", default=[300, 500, 800], help="moving-average levels")
    p.add_argument("--drop-after", type=float, default=700, help="measure falls once the moving average got here")
    p.add_argument("--window", type=int, default=100, help="episodes in the moving average")
    p.add_argument("--minutes", action="store_true", help="also the wall-clock minutes to each target")
    p.add_argument("--out", type=Path, default=None, help="frames-to-target against workers, as a PNG")
    p.add_argument("--json", type=Path, default=None, help="write the rows and the efficiency table here")
    p.add_argument(
        "--plot-variants", nargs="+", default=None, metavar="VARIANT[=LABEL]",
        help="--out: only these (all), each under LABEL in the legend where given",
    )  # fmt: skip
    p.add_argument("--plot-targets", type=float, nargs="+", default=None, help="--out: only these (--targets)")
    p.add_argument(
        "--baseline", default=None, metavar="VARIANT",
        help="also E(W) against this variant's 2-worker runs, after each variant's own (e.g. the default's)",
    )  # fmt: skip
    args = p.parse_args(argv)
    if problem := picture_problem("--out", args.out):
        p.error(problem)
    try:
        candidates = [(d, "") for d in sorted(args.folder.iterdir()) if d.is_dir()] if args.folder else []
        for item in args.run:
            name, sep, path = item.partition("=")
            if not sep or not NAME.match(name):
                p.error(f"--run takes NAME=PATH with NAME like w2-default-seed1, got {item!r}")
            candidates.append((Path(path), name))
    except OSError as e:
        print(f"a3c.tools.efficiency: error: {e}", file=sys.stderr)
        return 2
    rows = []
    for run_dir, name in candidates:
        try:
            row = run_row(run_dir, args.targets, args.window, args.drop_after, name)
        except (OSError, ValueError) as e:  # a run that has not finished an episode yet, a missing folder
            print(f"a3c.tools.efficiency: left out: {e}", file=sys.stderr)
            continue
        if row:
            rows.append(row)
    if not rows:
        print(
            "a3c.tools.efficiency: error: no run named w<W>-<variant>-seed<S> (a folder of them, or --run)",
            file=sys.stderr,
        )
        return 2
    rows.sort(key=lambda r: (r["variant"], r["workers"], r["seed"]))
    known = {r["variant"] for r in rows}
    labels = dict(v.partition("=")[::2] for v in args.plot_variants or [])
    plotted = list(labels) or None
    labels = {v: text for v, text in labels.items() if text}
    unknown = [v for v in plotted or [] if v not in known]
    missing = [t for t in args.plot_targets or [] if t not in args.targets]
    problem = ""
    if args.baseline and not any(r["variant"] == args.baseline and r["workers"] == 2 for r in rows):
        problem = f"--baseline {args.baseline}: no 2-worker run of that variant"
    elif unknown:
        problem = f"--plot-variants {unknown[0]}: no such variant"
    elif missing:
        problem = f"--plot-targets {missing[0]:g}: not in --targets"
    if problem:
        print(f"a3c.tools.efficiency: error: {problem}", file=sys.stderr)
        return 2
    print(format_rows(rows, args.targets, args.drop_after, args.minutes))
    table = efficiency(rows, args.targets)
    print_efficiency(table)
    against = None
    if args.baseline:
        against = efficiency(rows, args.targets, args.baseline)
        print(f"\nagainst {args.baseline}'s 2-worker runs (--baseline):")
        print_efficiency(against, args.baseline)
    if args.out:
        plot(rows, args.plot_targets or args.targets, args.out, plotted, labels)
    if args.json:
        data = {"rows": rows, "efficiency": table}
        if against is not None:
            data["efficiency_against_baseline"] = {"baseline": args.baseline, "table": against}
        args.json.write_text(json.dumps(data, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
