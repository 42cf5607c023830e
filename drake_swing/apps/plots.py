"""Figures of an experiment run: the paper's Figure 5 and Figure 8, from the run's log."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drake_swing.scenario import Scenario  # noqa: E402


def plot_experiment(name: str, log: dict, metrics: dict, scenario: Scenario, output: Path
                    ) -> list[Path]:
    """Writes NAME_fig5.png and NAME_fig8.png; returns their paths."""
    return [_figure5(name, log, scenario, output), _figure8(name, log, metrics, scenario, output)]


def _figure5(name: str, log: dict, scenario: Scenario, output: Path) -> Path:
    """phi_x: estimate at the camera rate, prediction at 125 Hz, truth (paper Figure 5)."""
    t0 = scenario.estimator.cutoff_s
    window = (log["t"] >= t0) & (log["t"] < t0 + 5.0)
    frames = (log["t_frame"] >= t0) & (log["t_frame"] < t0 + 5.0)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, i, label in ((axes[0], 0, "phi_x"), (axes[1], 1, "phi_y")):
        ax.plot(log["t"][window], np.degrees(log["phi_true"][window, i]), "k-", lw=1,
                label="truth")
        ax.step(log["t_frame"][frames], np.degrees(log["phi_hat"][frames, i]), "b-", where="post",
                lw=1, label="estimate (camera rate)")
        ax.plot(log["t"][window], np.degrees(log["phi_pred"][window, i]), "r-", lw=1,
                label="prediction (125 Hz)")
        ax.set_ylabel(f"{label} [deg]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("t [s]")
    axes[0].set_title(f"{name}: visual sensing dynamics compensation (Figure 5)")
    path = output / f"{name}_fig5.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _figure8(name: str, log: dict, metrics: dict, scenario: Scenario, output: Path) -> Path:
    """theta evolution (step 1) and the trolley states and tool error (paper Figure 8)."""
    truth = metrics["theta_true"]
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex="col")
    labels = ("theta1 [deg]", "theta2 [deg]", "theta3 [m]")
    scale = (180 / np.pi, 180 / np.pi, 1.0)
    for i in range(3):
        ax = axes[i, 0]
        ax.plot(log["t_frame"], log["theta_hat"][:, i] * scale[i], "g-", lw=1)
        ax.axhline(truth[i] * scale[i], color="k", ls="--", lw=1)
        ax.axvline(scenario.estimator.cutoff_s, color="grey", ls=":", lw=1)
        ax.set_ylabel(labels[i])
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_title("parameter estimate (dashed: truth)")
    axes[2, 0].set_xlabel("t [s]")
    step4 = log["step4"]
    for i, label in ((0, "phi_x"), (1, "phi_y")):
        ax = axes[i, 1]
        ax.plot(log["t"], np.degrees(log["phi_true"][:, i]), "b-", lw=1)
        if step4.any():
            ax.axvspan(log["t"][step4][0], log["t"][step4][-1], color="orange", alpha=0.15)
        ax.set_ylabel(f"{label} [deg]")
        ax.grid(True, alpha=0.3)
    axes[0, 1].set_title("trolley state (shaded: step 4)")
    ax = axes[2, 1]
    error = np.linalg.norm(log["p_BE"] - log["p_BE_desired"], axis=1) * 1e3
    ax.plot(log["t"][step4], error[step4], "m-", lw=1)
    ax.set_ylabel("tool error in B [mm]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    fig.suptitle(f"{name}: {metrics['outcome']}, "
                 f"max error {metrics['ee_error_mm']['max']:.2f} mm (Figure 8)")
    path = output / f"{name}_fig8.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
