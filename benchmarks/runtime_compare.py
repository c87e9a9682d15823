"""The runtime benchmark of two versions side by side: a git revision against the working tree.

    python -m benchmarks.runtime_compare --base REV [--rounds 3] [--robots 20 100]
        [--realtime 20@20 20@50] [--rt-priority 0 10] [--estimator measured kalman] [--ticks 300]
        [--out benchmarks/results/runtime_compare.json]

This machine's speed drifts by a third within an hour (other guests of the host), so a figure
measured now cannot be compared with one measured this morning. This runs `runtime_speed` on
each version in turn, round after round, so both see the same machine, and keeps the median of
each figure. The two take turns at going first (base first in odd rounds), so that a drift
within a round favours neither. Each round's two figures also make a pair: the median of the
pairs' ratios (tree / base), their range and how many rounds the tree won are printed and kept
(`paired`), which says more than two medians when the rounds spread widely; the host's speed
after each run is kept beside them (`host_by_round`, benchmarks.timing.host_probe). The base
revision is extracted with `git archive` into a temporary directory and runs with this
checkout's virtual environment.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from benchmarks.runtime_speed import add_estimator, add_rt_priority, summary
from benchmarks.timing import write_result

REPO = Path(__file__).resolve().parents[1]
# The figures paired round by round, and whether a higher value is better.
PAIRED = {
    "ticks_per_s": True,
    "cpu_ms_per_tick": False,
    "mocap_to_cmd_ms_p50": False,
    "mocap_to_cmd_ms_p99": False,
    "peer_age_ms_p99": False,
    "missed_commands": False,
}


def extract(rev: str, into: Path) -> str:
    """The tree of rev into `into`; returns the full commit id."""
    commit = subprocess.run(
        ["git", "rev-parse", "--verify", f"{rev}^{{commit}}"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=False,
    )
    if commit.returncode != 0:
        sys.exit(f"runtime_compare: --base {rev!r} is not a commit of {REPO}")
    archive = into / "base.tar"
    subprocess.run(["git", "archive", "-o", str(archive), rev], cwd=REPO, check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(into / "tree", filter="data")
    return commit.stdout.strip()


def run(tree: Path, args, out: Path) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.runtime_speed", "--ticks", str(args.ticks)]
    cmd += ["--robots", *map(str, args.robots), "--realtime", *args.realtime, "--out", str(out)]
    if args.rt_priority != [0]:  # a base older than the option runs the normal scheduler only
        cmd += ["--rt-priority", *map(str, args.rt_priority)]
    if args.estimator != ["measured"]:  # nor is a base older than this one asked for another
        cmd += ["--estimator", *args.estimator]
    subprocess.run(cmd, cwd=tree, check=True, capture_output=True, timeout=1800)
    return json.loads(out.read_text())  # its runs, and the host after them (newer revisions)


def paired(by_round: dict[str, list[list[dict]]]) -> list[dict]:
    """Per run of the list, each figure's ratio tree / base in every round: the median, the
    range and the rounds in which the tree did better (by_round: [version][round][run], as
    `summary` gives each round)."""
    rounds = list(zip(by_round["base"], by_round["tree"], strict=True))
    rows = []
    for i, first in enumerate(by_round["base"][0]):
        row = {k: first[k] for k in ("robots", "rate_hz", "rt_priority")}
        row["estimator"] = first.get("estimator", "measured")
        for key, higher_is_better in PAIRED.items():
            if key == "ticks_per_s" and row["rate_hz"]:
                continue  # a realtime run's rate is fixed
            pairs = [
                (tree[i][key], base[i][key])
                for base, tree in rounds
                if base[i].get(key) and tree[i].get(key) is not None
            ]
            if not pairs:
                continue
            ratios = [t / b for t, b in pairs]
            better = sum((t > b) if higher_is_better else (t < b) for t, b in pairs)
            row[key] = {
                "ratio_median": round(statistics.median(ratios), 3),
                "ratio_range": [round(min(ratios), 3), round(max(ratios), 3)],
                "tree_better_rounds": f"{better} of {len(ratios)}",
            }
        rows.append(row)
    return rows


def paired_table(rows: list[dict]) -> str:
    """The pairs as lines of text, one per run and figure."""
    lines = ["run | figure | tree / base: median (range) | rounds the tree did better"]
    for row in rows:
        run = f"N = {row['robots']}" + (f" @ {row['rate_hz']:g} Hz" if row["rate_hz"] else "")
        run += f", rt {row['rt_priority']}" + (
            f", {row['estimator']}" if row.get("estimator", "measured") != "measured" else ""
        )
        for key in PAIRED:
            if key in row:
                p = row[key]
                low, high = p["ratio_range"]
                lines.append(
                    f"{run} | {key} | {p['ratio_median']} ({low}-{high})"
                    f" | {p['tree_better_rounds']}"
                )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, help="git revision to compare the working tree with")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--robots", type=int, nargs="*", default=[20, 100])
    ap.add_argument("--realtime", nargs="*", default=["20@20", "20@50"], metavar="N@HZ")
    add_rt_priority(ap)
    add_estimator(ap)
    ap.add_argument("--ticks", type=int, default=300)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/runtime_compare.json"))
    args = ap.parse_args()
    samples: dict[str, list[list[dict]]] = {"base": [], "tree": []}
    hosts: dict[str, list[dict | None]] = {"base": [], "tree": []}  # host_probe after each
    with tempfile.TemporaryDirectory(prefix="zenswarm-compare-") as tmp:
        commit = extract(args.base, Path(tmp))
        trees = {"base": Path(tmp) / "tree", "tree": REPO}
        for r in range(args.rounds):
            order = list(trees.items())
            for name, tree in order if r % 2 == 0 else order[::-1]:
                doc = run(tree, args, Path(tmp) / f"{name}.json")
                samples[name].append(doc["runs"])
                hosts[name].append(doc.get("host"))
            print(f"round {r + 1}/{args.rounds} done", flush=True)
    result = {
        "base": commit,
        "rounds": args.rounds,
        "ticks": args.ticks,
        "rt_priority": args.rt_priority,
        "estimator": args.estimator,
        "medians": {name: summary(runs) for name, runs in samples.items()},
        # Each round's figures too, to see the spread behind a median: [version][round][run].
        "by_round": {
            name: [summary([runs]) for runs in rounds] for name, rounds in samples.items()
        },
    }
    result["paired"] = paired(result["by_round"])
    result["host_by_round"] = hosts
    write_result(args.out, "runtime_compare", result)
    print(json.dumps(result["medians"], indent=1))
    print(paired_table(result["paired"]))


if __name__ == "__main__":
    main()
