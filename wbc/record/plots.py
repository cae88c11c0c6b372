"""Pictures of a run: tracking, joints, forces and cycle times (PNG, headless).

The time plots of a long run show every ``stride``-th cycle, at most :data:`MAX_POINTS` per curve
(a figure 1200 pixels wide shows no more; the title says when cycles were left out); the cycle-time
histogram counts every cycle.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: The most cycles a time plot draws per curve.
MAX_POINTS = 20_000


def decimated(
    signals: dict[str, np.ndarray], max_points: int = MAX_POINTS
) -> tuple[dict[str, np.ndarray], int]:
    """Every ``stride``-th row of each signal (views, no copy) with the smallest stride that leaves at
    most ``max_points`` rows, and that stride."""
    n = len(signals["t"])
    stride = max(1, -(-n // max_points))
    return {name: values[::stride] for name, values in signals.items()}, stride


def _shown(stride: int) -> str:
    return "" if stride == 1 else f" (every {stride}th cycle shown)"


def _shade_engaged(ax: plt.Axes, t: np.ndarray, engaged: np.ndarray) -> None:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], engaged.astype(int), [0]])))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[start], t[stop - 1], color="tab:green", alpha=0.08, lw=0)


def _figures(metrics: dict | None, *pairs: tuple[str, str, str]) -> str:
    """``label value`` for each (label, metrics key, format) present in ``metrics``."""
    if not metrics:
        return ""
    shown = [
        f"{label} {format(metrics[key], fmt)}" for label, key, fmt in pairs if metrics.get(key) is not None
    ]
    return ": " + ", ".join(shown) if shown else ""


def plot_tracking(
    signals: dict[str, np.ndarray], path: Path, stride: int = 1, metrics: dict | None = None
) -> None:
    t, engaged = signals["t"][:, 0], signals["engaged"][:, 0] > 0.5
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for i, (ax, axis) in enumerate(zip(axes[:3], "xyz", strict=True)):
        _shade_engaged(ax, t, engaged)
        ax.plot(t, signals["target_pos"][:, i], "k--", lw=1.2, label="target (scaled master)")
        ax.plot(t, signals["ee_pos"][:, i], "tab:red", lw=1.0, label="tool (simulated)")
        ax.set_ylabel(f"{axis} [m]")
    axes[0].legend(loc="upper right", fontsize=8)
    error = 1e3 * np.linalg.norm(signals["ee_pos"] - signals["target_pos"], axis=1)
    _shade_engaged(axes[3], t, engaged)
    axes[3].plot(t, error, "tab:blue", lw=1.0)
    axes[3].set_ylabel("|error| [mm]")
    axes[3].set_xlabel("time [s]  (green: clutch engaged)")
    fig.suptitle(
        "End-effector target vs actual"
        + _figures(
            metrics,
            ("free-motion RMS", "position_rms_mm", ".2f"),
            ("mm, peak", "position_max_mm", ".2f"),
            ("mm, delay", "tracking_delay_ms", ".0f"),
        )
        + (" ms" if metrics and metrics.get("tracking_delay_ms") is not None else "")
        + _shown(stride)
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_joints(signals: dict[str, np.ndarray], path: Path, stride: int = 1) -> None:
    t = signals["t"][:, 0]
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for j, ax in enumerate(axes.T.ravel()):
        ax.plot(t, np.degrees(signals["q_ref"][:, j]), "k--", lw=1.2, label="reference (IK)")
        ax.plot(t, np.degrees(signals["q"][:, j]), "tab:red", lw=1.0, label="measured")
        ax.set_ylabel(f"J{j + 1} [deg]")
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Joints vs references" + _shown(stride))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_forces(
    signals: dict[str, np.ndarray],
    force_scale: float,
    rotation: np.ndarray,
    path: Path,
    stride: int = 1,
    metrics: dict | None = None,
) -> None:
    """The true contact force (a simulated arm's; else the wrist sensor's ``wrench``) against what the
    slave commands the Touch and, where the master ran in the same process, what the Touch rendered."""
    t = signals["t"][:, 0]
    contact = signals["contact_force"] if "contact_force" in signals else signals["wrench"][:, :3]
    label = "|contact force| at the tool" if "contact_force" in signals else "|wrist sensor force|"
    expected = force_scale * contact @ rotation
    command, rendered = signals["master_command"], signals.get("master_force")
    fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    axes[0].plot(t, np.linalg.norm(contact, axis=1), "tab:red", lw=1.0, label=label)
    if "press_force" in signals:
        axes[0].plot(t, signals["press_force"][:, 0], "k--", lw=1.0, label="press force commanded")
    axes[0].set_ylabel("slave [N]")
    axes[0].set_title(
        "press"
        + _figures(
            metrics,
            ("breaks", "contact_breaks", "d"),
            ("force CV", "contact_force_cv", ".1%"),
            ("impact / steady", "impact_ratio", ".2f"),
            ("Touch force CV", "master_force_cv", ".1%"),
        ),
        fontsize=9,
    )
    axes[0].legend(fontsize=8)
    for i, axis in enumerate("xyz"):
        axes[1].plot(t, expected[:, i], "--", lw=1.2, color=f"C{i}", label=f"scale x contact, Touch {axis}")
        axes[1].plot(t, command[:, i], lw=1.0, color=f"C{i}", label=f"commanded to Touch, {axis}")
        if rendered is not None:
            axes[1].plot(
                t, rendered[:, i], lw=0.5, color=f"C{i}", alpha=0.35, label=f"rendered (passivity), {axis}"
            )
    axes[1].set_ylabel("master [N]")
    axes[1].set_xlabel("time [s]")
    axes[1].legend(fontsize=7, ncol=3)
    fig.suptitle(f"Contact force vs reflected force (force scale {force_scale:g})" + _shown(stride))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_cycle_times(signals: dict[str, np.ndarray], period_s: float, path: Path) -> None:
    """Histogram of the control cycle's compute time and, for a paced run, of the slave loop
    iteration's work (the controller, its link end, the physics, the recording) against the period."""
    cycle = signals["cycle_us"][:, 0]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    series = [("control cycle", cycle, "tab:blue")]
    if "loop_us" in signals:
        series.append(("slave loop iteration", signals["loop_us"][:, 0], "tab:green"))
    top = max(1.1 * period_s * 1e6, *(1.2 * float(np.percentile(values, 99.9)) for _, values, _ in series))
    bins = np.linspace(0.0, top, 120)
    for name, values, color in series:
        median, p99 = np.median(values), np.percentile(values, 99)
        ax.hist(values, bins=bins, color=color, alpha=0.6, log=True,
                label=f"{name}: median {median:.0f} µs, p99 {p99:.0f} µs")  # fmt: skip
    ax.axvline(period_s * 1e6, color="tab:red", label=f"period {period_s * 1e6:.0f} µs")
    ax.set_xlabel("compute time [µs] (beyond the axis: the slowest 0.1 %)")
    ax.set_ylabel("cycles")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_run(
    signals: dict[str, np.ndarray],
    out: Path,
    force_scale: float,
    rotation: np.ndarray,
    period_s: float,
    metrics: dict | None = None,
) -> list[Path]:
    """All four pictures into ``out`` (``metrics``, if given, titles them; none for a run that recorded
    no cycle); returns their paths."""
    if len(signals["t"]) == 0:
        return []
    paths = [out / "tracking.png", out / "joints.png", out / "forces.png", out / "cycle_times.png"]
    shown, stride = decimated(signals)
    plot_tracking(shown, paths[0], stride, metrics)
    plot_joints(shown, paths[1], stride)
    plot_forces(shown, force_scale, rotation, paths[2], stride, metrics)
    plot_cycle_times(signals, period_s, paths[3])
    return paths
