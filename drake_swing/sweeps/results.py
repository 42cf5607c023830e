"""A sweep's output directory: per-trial files, the table, the summary, the plots.

    DIR/sweep.json         what was asked (space values, seed): --resume checks it
    DIR/runs.json          each invocation: trials run, elapsed time, executor
    DIR/trials/K/          scenario.yaml (runnable alone), result.json, metrics.json if it ran
    DIR/trials.csv         one row per finished trial: sampled values, metrics, outcome, time
    DIR/summary.json       counts, rates with Wilson 95 % intervals, timing
    DIR/*.png              outcome vs swing amplitude, load mass, latency; max tool error

A trial directory is built under a temporary name and renamed into place (atomic on one file
system), so DIR/trials/K exists only complete; a crash leaves at most a `.K.tmp*` directory,
which the next run removes. The table and the summary are rewritten (atomically) from the trial
directories after every trial, so they always hold each trial on disk exactly once.
"""

import csv
import io
import json
import math
import os
import shutil
import statistics
from pathlib import Path

from drake_swing.sweeps.executors import TrialResult
from drake_swing.sweeps.outcomes import OUTCOMES, flatten_metrics, wilson

TRIALS = "trials"


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def trial_dir(output: Path, index: int) -> Path:
    return output / TRIALS / str(index)


def finished(output: Path) -> set[int]:
    """Indices of the trials whose files are complete."""
    root = output / TRIALS
    if not root.is_dir():
        return set()
    return {int(p.name) for p in root.iterdir()
            if p.name.isdigit() and (p / "result.json").is_file()}


def remove_partial(output: Path) -> None:
    """Drops what an interrupted run left half-written (never a finished trial)."""
    root = output / TRIALS
    if root.is_dir():
        for p in root.iterdir():
            if p.name.startswith(".") and ".tmp" in p.name:
                shutil.rmtree(p, ignore_errors=True)


def write_trial(output: Path, result: TrialResult, scenario_yaml: str, values: dict) -> None:
    """Writes DIR/trials/K atomically: scenario.yaml, result.json and metrics.json."""
    final = trial_dir(output, result.index)
    tmp = final.with_name(f".{result.index}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    (tmp / "scenario.yaml").write_text(scenario_yaml)
    if result.metrics is not None:
        (tmp / "metrics.json").write_text(json.dumps(result.metrics, indent=2))
    record = {"trial": result.index, "outcome": result.outcome, "message": result.message,
              "wall_time_s": round(result.wall_time_s, 3), "attempts": result.attempts,
              "worker": result.worker, "values": values}
    (tmp / "result.json").write_text(json.dumps(record, indent=2))
    if final.exists():  # a stale copy of this trial (never one --resume would skip)
        shutil.rmtree(final)
    os.replace(tmp, final)


def read_row(output: Path, index: int) -> dict:
    """Trial `index` as one flat row: outcome, time, sampled values, flattened metrics."""
    d = trial_dir(output, index)
    record = json.loads((d / "result.json").read_text())
    row = {"trial": index, "outcome": record["outcome"],
           "wall_time_s": record["wall_time_s"], "attempts": record["attempts"]}
    row.update({k: v for k, v in record["values"].items() if k != "trial"})
    if (d / "metrics.json").is_file():
        metrics = flatten_metrics(json.loads((d / "metrics.json").read_text()))
        # The trial's own clock is the row's wall_time_s; the loop's is kept apart.
        metrics["loop_wall_time_s"] = metrics.pop("wall_time_s", None)
        row.update(metrics)
    row["message"] = record["message"]
    return row


def read_rows(output: Path) -> list[dict]:
    """One flat row per finished trial, in trial order."""
    return [read_row(output, index) for index in sorted(finished(output))]


def write_csv(output: Path, rows: list[dict]) -> None:
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    # The message last: it is free text and often long.
    if "message" in columns:
        columns.remove("message")
        columns.append("message")
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
    _atomic_text(output / "trials.csv", buffer.getvalue())


def summarize(rows: list[dict], requested: int, seed: int, space: str, jobs: int | None,
              elapsed_s: float | None) -> dict:
    n = len(rows)
    counts = {name: sum(r["outcome"] == name for r in rows) for name in OUTCOMES}
    rates = {}
    for name, k in counts.items():
        lo, hi = wilson(k, n)
        rates[name] = {"rate": round(k / n, 4) if n else None,
                       "wilson95": [round(lo, 4), round(hi, 4)]}
    ran = [r["wall_time_s"] for r in rows if r["outcome"] != "error"]
    mean = sum(ran) / len(ran) if ran else math.nan
    summary = {
        "trials": n, "outcomes": counts, "rates": rates,
        "requested_trials": requested, "seed": seed, "space": space,
        "wall_time_s": {"mean_per_trial": round(mean, 2) if ran else None,
                        "max_per_trial": round(max(ran), 2) if ran else None,
                        "this_run_elapsed": None if elapsed_s is None else round(elapsed_s, 1),
                        "this_run_jobs": jobs},
        # One trial occupies one core for its wall time.
        "trials_per_core_hour": round(3600.0 / mean, 2) if ran else None,
        "errors": {str(r["trial"]): r["message"] for r in rows if r["outcome"] == "error"},
        "accuracy": accuracy(rows),
        "hook_facing": hook_facing(rows),
    }
    return summary


def hook_facing(rows: list[dict]) -> dict | None:
    """Loaded among the trials whose true hook faced the robot at some time of the go window
    (metrics `approach_open_s` > 0); the others had it turned away throughout, so no estimate
    could have started the approach from this cell's home pose."""
    known = [r for r in rows if isinstance(r.get("approach_open_s"), int | float)]
    if not known:
        return None
    facing = [r for r in known if r["approach_open_s"] > 0]
    loaded = sum(r["outcome"] == "loaded" for r in facing)
    lo, hi = wilson(loaded, len(facing))
    return {"trials": len(known), "turned_away": len(known) - len(facing),
            "facing": len(facing), "loaded": loaded,
            "rate": round(loaded / len(facing), 4) if facing else None,
            "wilson95": [round(lo, 4), round(hi, 4)]}


# The estimator's accuracy over the trials that ran (issue goals: theta1, theta2 within 0.1 deg
# at the cut-off, angle RMSE after it at most 0.1 deg on every axis).
ACCURACY = {"theta_error_deg.1": 0.1, "theta_error_deg.2": 0.1, "angle_rmse_deg.x": 0.1,
            "angle_rmse_deg.y": 0.1, "angle_rmse_deg.z": 0.1}


def accuracy(rows: list[dict]) -> dict:
    """Per accuracy column: median and max of |value|, and the share within its goal."""
    out = {}
    for key, goal in ACCURACY.items():
        values = sorted(abs(r[key]) for r in rows if isinstance(r.get(key), int | float)
                        and math.isfinite(r[key]))
        if not values:
            out[key] = None
            continue
        out[key] = {"median": round(statistics.median(values), 5), "max": round(values[-1], 5),
                    "goal": goal, "trials": len(values),
                    "within_goal": sum(v <= goal for v in values)}
    return out


def log_run(output: Path, run: dict) -> None:
    """Appends one invocation's figures to DIR/runs.json (a resumed sweep has several)."""
    _atomic_text(output / "runs.json", json.dumps(runs(output) + [run], indent=2))


def runs(output: Path) -> list[dict]:
    path = output / "runs.json"
    return json.loads(path.read_text()) if path.is_file() else []


def write_summary(output: Path, summary: dict) -> None:
    _atomic_text(output / "summary.json", json.dumps(summary, indent=2) + "\n")


def table(summary: dict) -> str:
    """The printed (and README) table: outcome, count, rate, Wilson 95 % interval."""
    n = summary["trials"]
    lines = [f"| outcome | trials (of {n}) | rate | Wilson 95 % |", "|---|---:|---:|---|"]
    for name in OUTCOMES:
        k = summary["outcomes"][name]
        r = summary["rates"][name]
        lo, hi = r["wilson95"]
        rate = "-" if r["rate"] is None else f"{100 * r['rate']:.1f} %"
        lines.append(f"| {name} | {k} | {rate} | [{100 * lo:.1f}, {100 * hi:.1f}] % |")
    f = summary.get("hook_facing")
    if f and f["facing"]:
        lo, hi = f["wilson95"]
        lines += ["", "Hook turned away from the robot for the whole go window: "
                  f"{f['turned_away']} of {f['trials']}; loaded where it faced the robot: "
                  f"{f['loaded']} of {f['facing']} ({100 * f['rate']:.1f} %, Wilson 95 % "
                  f"[{100 * lo:.1f}, {100 * hi:.1f}] %)."]
    rows = [(key, a) for key, a in summary.get("accuracy", {}).items() if a]
    if rows:
        lines += ["", "| accuracy (deg) | median | max | within goal |", "|---|---:|---:|---|"]
        lines += [f"| {key} | {a['median']:.3f} | {a['max']:.3f} | {a['within_goal']} of "
                  f"{a['trials']} <= {a['goal']} |" for key, a in rows]
    return "\n".join(lines)


_COLOURS = {"loaded": "tab:green", "aborted": "tab:purple", "contact": "tab:red",
            "missed": "tab:orange", "error": "black"}
PLOTS = {"swing_amplitude_deg": ("outcome_vs_amplitude.png", "swing amplitude about rest (deg)"),
         "load_mass_kg": ("outcome_vs_load.png", "load mass (kg)"),
         "camera_timing.latency_mean_s": ("outcome_vs_latency.png", "mean camera latency (s)")}


def plot(output: Path, rows: list[dict]) -> list[Path]:
    """Outcome strips against three sampled values and a histogram of the max tool error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for key, (name, label) in PLOTS.items():
        fig, ax = plt.subplots(figsize=(6, 2.6), dpi=80)
        for i, o in enumerate(OUTCOMES):
            xs = [r[key] for r in rows if r["outcome"] == o and r.get(key) is not None]
            ax.scatter(xs, [i] * len(xs), c=_COLOURS[o], s=25, alpha=0.8)
        ax.set_yticks(range(len(OUTCOMES)), [f"{o} ({sum(r['outcome'] == o for r in rows)})"
                                             for o in OUTCOMES])
        ax.set_xlabel(label)
        ax.set_ylim(-0.5, len(OUTCOMES) - 0.5)
        ax.grid(axis="x", alpha=0.3)
        ax.set_title(f"outcome vs {label} ({len(rows)} trials)", fontsize=9)
        fig.tight_layout()
        fig.savefig(output / name)
        plt.close(fig)
        paths.append(output / name)
    fig, ax = plt.subplots(figsize=(6, 2.6), dpi=80)
    errors = [r["ee_error_mm.max"] for r in rows
              if isinstance(r.get("ee_error_mm.max"), int | float)
              and math.isfinite(r["ee_error_mm.max"])]
    if errors:
        # Log bins: a failed trial is off by centimetres to decimetres, a loaded one by < 6 mm.
        lo, hi = max(min(min(errors), 1.0), 0.01), max(max(errors), 10.0)
        bins = [lo * (hi / lo) ** (i / 30) for i in range(31)]
        ax.hist(errors, bins=bins, color="tab:blue")
        ax.set_xscale("log")
    ax.axvline(6.0, color="k", ls="--", lw=1, label="loading tolerance 6 mm")
    ax.set_xlabel("max tool error during step 4 (mm)")
    ax.set_ylabel("trials")
    ax.legend(fontsize=8)
    ax.set_title(f"max tool error ({len(errors)} trials that ran)", fontsize=9)
    fig.tight_layout()
    fig.savefig(output / "tool_error_hist.png")
    plt.close(fig)
    paths.append(output / "tool_error_hist.png")
    return paths
