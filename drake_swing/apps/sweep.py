"""`drake-swing sweep`: randomized closed-loop trials over a space file, locally or on Ray.

Order of work: every check that can fail (space file, base scenario and overlays, output
directory, --resume consistency: seed, space values and each finished trial's scenario, Ray
installed) runs before the first trial, so a mistake costs
one line, not an hour. Then the trials still missing from DIR are sampled (drake_swing.sweeps.
sampling), run by the executor, and each is written as its result arrives; the table and the
summary are refreshed after every trial, and the plots at the end. Ctrl-C (or SIGTERM) stops
the executor: the trials in flight are lost, the finished ones stay, and `--resume` completes
the sweep; run with --resume when nothing is missing, it only re-summarizes.
"""

import argparse
import json
import os
import signal
import socket
import sys
import time
from pathlib import Path

from pydrake.common.yaml import yaml_dump_typed
from tqdm import tqdm

from drake_swing.scenario import Scenario, ScenarioError, load_scenario
from drake_swing.sweeps import results
from drake_swing.sweeps.executors import Executor, LocalExecutor, TrialTask
from drake_swing.sweeps.sampling import sample_trial
from drake_swing.sweeps.space import SweepSpace, load_space, scenario_path


def _fail(message: str) -> ScenarioError:
    return ScenarioError(message)


def _check_output(output: Path, resume: bool, record: dict) -> None:
    """Refuses to mix sweeps in one directory, before any work."""
    sweep_file = output / "sweep.json"
    if output.exists() and not output.is_dir():
        raise _fail(f"--output {output}: is a file; name a directory")
    has_trials = bool(results.finished(output)) or sweep_file.is_file()
    if has_trials and not resume:
        raise _fail(f"--output {output} already holds a sweep: add --resume to complete it, or "
                    "choose a new --output")
    if resume and sweep_file.is_file():
        previous = json.loads(sweep_file.read_text())
        for key in ("seed", "space_values"):
            if previous.get(key) != record[key]:
                what = "--seed" if key == "seed" else "--space file's values"
                raise _fail(f"--resume: {what} differ from the sweep in {output} (it used "
                            f"seed {previous.get('seed')} and space {previous.get('space')}): "
                            "use the same, or a new --output")


def _check_finished_trials(output: Path, done: set[int], space: SweepSpace, base: Scenario,
                           seed: int) -> None:
    """Refuses a resume whose trials would differ from the finished ones: the space file and
    seed can be the same while the product's defaults (`Scenario()`) or an overlaid scenario
    file changed, and a table must not mix the two."""
    for k in sorted(done):
        text = yaml_dump_typed(sample_trial(space, base, seed, k).scenario)
        if text != (results.trial_dir(output, k) / "scenario.yaml").read_text():
            raise _fail(f"--resume: trial {k} in {output} ran another scenario than this space "
                        "and seed give now (the defaults or a scenario file changed since): "
                        "use a new --output")


def _executor(args: argparse.Namespace) -> Executor:
    if args.ray is None:
        return LocalExecutor(args.jobs)
    try:
        import ray  # noqa: F401
    except ImportError as e:
        raise _fail("--ray needs Ray: pip install 'drake-swing[ray]'") from e
    from drake_swing.sweeps.executors import RayExecutor

    if ":" in args.ray:  # ray.init retries an unreachable address for minutes: probe it first
        host, _, port = args.ray.rpartition(":")
        try:
            socket.create_connection((host, int(port)), timeout=5.0).close()
        except (OSError, ValueError) as e:
            raise _fail(f"--ray {args.ray}: no Ray head there ({e}); start one with "
                        "`ray start --head`, or use --ray local") from e
    try:
        return RayExecutor(args.ray, args.jobs)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise _fail(f"--ray {args.ray}: cannot start or reach Ray ({' '.join(str(e).split())}); "
                    "start a cluster with `ray start --head` or use --ray local") from e


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM ends the sweep like Ctrl-C: finished trials are kept


def main(args: argparse.Namespace) -> int:
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    args.jobs = jobs
    if args.trials < 1:
        raise _fail(f"--trials {args.trials}: must be >= 1")
    if jobs < 1:
        raise _fail(f"--jobs {jobs}: must be >= 1")
    if args.seed < 0:
        raise _fail(f"--seed {args.seed}: must be >= 0")
    space = load_space(args.space)
    overlays = [scenario_path(name, args.space.parent) for name in space.scenarios]
    base = load_scenario(overlays, space.scenario_text or None)
    output: Path = args.output
    # The parsed space, not the file's text: editing a comment does not block a resume.
    record = {"space": str(args.space), "space_values": yaml_dump_typed(space), "seed": args.seed}
    _check_output(output, args.resume, record)
    done = results.finished(output)
    _check_finished_trials(output, done, space, base, args.seed)
    trials = {}
    for k in range(args.trials):  # sampling can still fail on the space: before any output
        if k not in done:
            trial = sample_trial(space, base, args.seed, k)
            trials[k] = (trial, yaml_dump_typed(trial.scenario))
    if args.ray is not None:
        executor = _executor(args)  # connects now: a wrong address fails before any trial
    output.mkdir(parents=True, exist_ok=True)
    results.remove_partial(output)
    (output / results.TRIALS).mkdir(exist_ok=True)
    (output / "sweep.json").write_text(json.dumps(record, indent=2))
    tasks = [TrialTask(k, text, space.trial_timeout_s) for k, (_, text) in trials.items()]
    print(f"sweep: {len(done)} of {args.trials} trials already in {output}, running "
          f"{len(tasks)} on {'Ray ' + args.ray if args.ray else f'{jobs} local processes'}",
          file=sys.stderr)

    start = time.perf_counter()
    interrupted = False
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        if tasks:
            if args.ray is None:
                executor = _executor(args)
            with executor, tqdm(total=len(tasks), unit="trial", desc="sweep",
                                disable=args.no_progress, mininterval=5.0) as bar:
                loaded = 0
                table = {row["trial"]: row for row in results.read_rows(output)}
                for n, result in enumerate(executor.run(tasks), 1):
                    trial, text = trials[result.index]
                    results.write_trial(output, result, text, trial.values)
                    # Read back what was written: the table holds exactly the files on disk.
                    table[result.index] = results.read_row(output, result.index)
                    rows = [table[k] for k in sorted(table)]
                    results.write_csv(output, rows)
                    results.write_summary(output, results.summarize(
                        rows, args.trials, args.seed, str(args.space), jobs, None))
                    loaded += result.outcome == "loaded"
                    bar.update(1)  # before the postfix, whose refresh then shows the count
                    bar.set_postfix_str(f"loaded {loaded}/{n} ({100 * loaded / n:.0f} %), "
                                        f"last: trial {result.index} {result.outcome}")
        elif args.ray is not None:
            executor.close()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        signal.signal(signal.SIGTERM, previous)
    elapsed = time.perf_counter() - start
    if tasks:
        results.log_run(output, {"ran": len(tasks), "elapsed_s": round(elapsed, 1),
                                 "executor": f"ray {args.ray}" if args.ray else f"local {jobs}",
                                 "interrupted": interrupted})

    # Trials 0..N-1: a larger sweep in DIR is not this one's table.
    rows = [r for r in results.read_rows(output) if r["trial"] < args.trials]
    summary = results.summarize(rows, args.trials, args.seed, str(args.space), jobs,
                                elapsed if tasks else None)
    summary["runs"] = results.runs(output)
    results.write_csv(output, rows)
    results.write_summary(output, summary)
    results.plot(output, rows)
    print(results.table(summary))
    per_hour = summary["trials_per_core_hour"]
    print(f"{len(rows)} of {args.trials} trials in {output}/ "
          f"({per_hour} trials per core-hour)" if per_hour else f"results in {output}/")
    if interrupted:
        print(f"sweep: interrupted; the finished trials are kept: rerun with --resume to run "
              f"the {args.trials - len(rows)} missing", file=sys.stderr)
        return 130
    return 0
