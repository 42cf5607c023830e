"""A trial's outcome from its metrics, the metrics flattened for a table, and rate intervals.

Outcomes, one per trial, nothing dropped:
  loaded   the part was loaded (Metrics.loading_ok: tool error within tolerance, no contact)
  aborted  the program aborted (no go, abort and retreat) or the simulated controller
           protective-stopped on a command the UR5 refuses (Metrics.abort_reason)
  contact  the robot touched the trolley (whatever else happened)
  missed   no contact, but the tool error exceeded the loading tolerance
  error    the trial did not finish: an exception, a killed worker or the per-trial timeout

The closed loop's own `Metrics.outcome` decides (drake_swing.apps.simulate.OUTCOMES); metrics
written before it existed are classified from loading_ok and contact.

Rates carry Wilson score 95 % intervals, which stay inside [0, 1] and are sensible at 0 or N
successes, unlike the normal approximation, for the small N of a sweep.
"""

import math

OUTCOMES = ("loaded", "aborted", "contact", "missed", "error")
Z95 = 1.959963984540054  # two-sided 95 % normal quantile


def outcome(metrics: dict) -> str:
    if "outcome" in metrics:
        return metrics["outcome"]
    if metrics["loading_ok"]:
        return "loaded"
    return "contact" if metrics["contact"] else "missed"


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (0, 1 for n = 0)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    # At 0 or n successes the bound is exactly 0 or 1; rounding would leave 1 - 1e-16.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


_AXES = {"angle_rmse_deg": "xyz", "prediction_rmse_deg": "xyz", "hold_rmse_deg": "xyz",
         "theta_true": "1234", "theta_hat": "1234", "theta_settle_s": "123"}


def flatten_metrics(metrics: dict) -> dict:
    """Every scalar of Metrics as one column: lists by axis, dicts by key, plus theta errors."""
    flat: dict = {}
    for key, value in metrics.items():
        if isinstance(value, dict):
            for k, v in value.items():
                flat[f"{key}.{k}"] = v
        elif isinstance(value, list) and all(isinstance(v, dict) for v in value):
            # Records (the retried aborts): one text column, "; "-separated.
            flat[key] = "; ".join(", ".join(f"{k} {v}" for k, v in item.items())
                                  for item in value)
        elif isinstance(value, list):
            names = _AXES.get(key, [str(i) for i in range(len(value))])
            for name, v in zip(names, value, strict=False):
                flat[f"{key}.{name}"] = v
        else:
            flat[key] = value
    true, hat = metrics.get("theta_true"), metrics.get("theta_hat")
    if true and hat:
        # theta1, theta2 are angles (reported in deg), theta3 a length (m).
        flat["theta_error_deg.1"] = round(math.degrees(hat[0] - true[0]), 5)
        flat["theta_error_deg.2"] = round(math.degrees(hat[1] - true[1]), 5)
        flat["theta_error_m.3"] = round(hat[2] - true[2], 6)
        if len(true) > 3 and len(hat) > 3:  # the rigid body's load share
            flat["theta_error.4"] = round(hat[3] - true[3], 6)
    return flat
