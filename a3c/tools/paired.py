"""Two evaluations of the same test seeds, compared episode by episode.

    python -m a3c.tools.paired A.json B.json [--json OUT]
    python -m a3c.tools.paired A1.json A2.json ... B.json     # A: the per-seed mean of several runs

A and B are `a3c.evaluate --json` files. Two scores over 100 episodes each carry a std of 80-180, so their
means alone differ by chance by tens of points. But both played the same tracks (episode i is seed + i in
each), and a hard track is hard for both: the per-episode differences A_i - B_i spread far less than the
returns do. Their mean, with its standard error (stdev / sqrt(n)), says whether A beat B on these tracks.
Given several A files (seeds of one recipe), A_i is their mean on track i: the recipe's expected return there,
which the differences then compare with B's. Files whose seeds differ are refused: their differences would
pair unrelated tracks.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path


class PairingError(ValueError):
    """Two evaluations that cannot be paired episode by episode."""


def load_eval(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise PairingError(f"{path}: not a readable a3c.evaluate JSON ({e})") from None
    if not isinstance(data, dict) or not isinstance(data.get("returns"), list) or "seed" not in data:
        raise PairingError(f"{path}: not an a3c.evaluate JSON (no 'returns' list and 'seed')")
    return data


def same_seeds(a: dict, b: dict, what: str) -> None:
    """Refuse two evaluations that did not play the same tracks."""
    na, nb = len(a["returns"]), len(b["returns"])
    if a["seed"] != b["seed"] or na != nb:
        raise PairingError(
            f"{what} played different seeds: {a['seed']}..{a['seed'] + na - 1} against {b['seed']}..{b['seed'] + nb - 1}"
        )


def mean_eval(evals: list[dict]) -> dict:
    """Several evaluations of the same seeds as one: each episode's return is their mean."""
    for other in evals[1:]:
        same_seeds(evals[0], other, "the A evaluations")
    return {"seed": evals[0]["seed"], "returns": [sum(r) / len(r) for r in zip(*(e["returns"] for e in evals))]}


def paired(a: dict, b: dict) -> dict:
    """The per-episode comparison of two evaluations of the same seeds: A - B."""
    same_seeds(a, b, "the evaluations")
    ra, rb = a["returns"], b["returns"]
    if len(ra) < 2:
        raise PairingError(f"{len(ra)} episode(s): a standard error needs at least 2")
    d = [x - y for x, y in zip(ra, rb)]
    mean = statistics.fmean(d)
    se = statistics.stdev(d) / math.sqrt(len(d))
    return {
        "episodes": len(d),
        "seed": a["seed"],
        "mean_a": statistics.fmean(ra),
        "mean_b": statistics.fmean(rb),
        "difference": mean,
        "standard_error": se,
        "z": mean / se if se > 0 else (math.copysign(math.inf, mean) if mean else 0.0),
        "a_better": sum(x > 0 for x in d),
        "b_better": sum(x < 0 for x in d),
    }


def describe(r: dict, name_a: str, name_b: str) -> str:
    tied = r["episodes"] - r["a_better"] - r["b_better"]
    return (
        f"A {name_a}: {r['mean_a']:.1f}\nB {name_b}: {r['mean_b']:.1f}\n"
        f"A - B over the same {r['episodes']} seeds ({r['seed']}..{r['seed'] + r['episodes'] - 1}): "
        f"{r['difference']:+.1f} ± {r['standard_error']:.1f} (mean ± standard error, {r['z']:+.1f} standard errors); "
        f"A higher in {r['a_better']}, B higher in {r['b_better']}, tied in {tied}"
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m a3c.tools.paired", description=__doc__.split("\n\n")[0])
    p.add_argument("a", type=Path, nargs="+", help="a3c.evaluate --json file(s); several: their per-seed mean")
    p.add_argument("b", type=Path, help="another, of the same seeds")
    p.add_argument("--json", type=Path, default=None, help="also write the comparison here (never overwrites)")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    # sys.exit, not a3c.exit_with: this tool never uses MPI, and exit_with would finalize an MPI that its caller
    # (a test process, say) had initialized and still needs
    if args.json is not None and args.json.exists():
        print(f"--json: {args.json} exists; not overwriting it", file=sys.stderr)
        sys.exit(2)
    try:
        r = paired(mean_eval([load_eval(a) for a in args.a]), load_eval(args.b))
    except PairingError as e:
        print(f"a3c.tools.paired: {e}", file=sys.stderr)
        sys.exit(2)
    name_a = str(args.a[0]) if len(args.a) == 1 else "the per-seed mean of " + ", ".join(map(str, args.a))
    print(describe(r, name_a, str(args.b)))
    if args.json is not None:
        args.json.write_text(json.dumps({"a": [str(a) for a in args.a], "b": str(args.b), **r}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
