"""`drake-swing sweep`: many randomized closed-loop trials, read as outcome rates.

Design (one direction of data, so that any executor fits):

- `space`: the typed space file (distributions over scenario keys), checked before any work;
- `sampling`: trial K's full Scenario, a pure function of (seed, K) and the space;
- `executors`: one interface, `Executor.run(tasks) -> results as they finish`, with a local
  process pool and Ray tasks; the worker function `run_trial` is the same for both and never
  touches the output directory (on a cluster the workers do not share it);
- `outcomes`: a trial's metrics -> loaded / aborted / contact / missed / error, and Wilson
  intervals of the rates;
- `results`: the driver writes each trial's files atomically as its result arrives, then
  regenerates trials.csv, summary.json and the plots from the trial directories, so a resumed or
  interrupted sweep always tabulates exactly the trials on disk.
"""
