"""Replay of the study's Fig. 16 on its planar model: the start-up jump, and the same run smoothed.

The Touch's joints 2 and 3 drive the slave's joints 2 and 3. Before the first packet arrives the
received reference is the study's uninitialised 0; then it leaps to the Touch's pose, about
(100°, −100°). The slave (the planar 2-DoF arm, integrated at 1 kHz) runs the study's law (34),

    τ = −K_P (q − q_d) − K_I ∫ (q − q_d) dt − K_D q̇ + g(q),   K_P = 8, K_I = 8, K_D = 3,

twice: with q_d the raw received reference (the jump of Fig. 16), and with q_d passed through
:class:`wbc.control.smoothing.ReferenceSmoother` seeded from the slave's measured state. One PNG compares
them, with each run's peak joint speed and acceleration.

Run from the repository root: ``python -m examples.seed_fig16 --out out/seed_fig16.png``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from wbc import JointLimits, PlanarArm, ReferenceSmoother, joint_limits, study_arm

DT = 1e-3  # s, the control and integration period
K_P, K_I, K_D = 8.0, 8.0, 3.0  # the study's gains (N·m/rad, N·m/(rad·s), N·m·s/rad)
FIRST_PACKET = 0.25  # s: the received reference is 0 until then
SLAVE_JOINTS = (1, 2)  # joints 2 and 3 of the A-2085-06, 0-based
#: Share of the hardware's velocity, acceleration and jerk limits the smoothed reference may use. Law
#: (34) damps the absolute speed (−K_D q̇), so the slave lags a moving reference by about K_D q̇_d/K_P
#: and the integral then unwinds that lag: on this move the slave's joint-2 speed peaks about 1.33×
#: the reference's. A reference at 100 % of the limits would therefore drive the slave ~33 % past them;
#: 70 % (< 1/1.33) leaves the feedback that headroom.
REFERENCE_HEADROOM = 0.7


def touch_joints(t: float) -> np.ndarray:
    """Scripted Touch joints 2 and 3 (rad): at (100°, −100°) when the first packet leaves, then an
    operator's slow sweep (±15° at 0.25 Hz on joint 2, ±20° at 0.2 Hz on joint 3)."""
    s = t - FIRST_PACKET
    return np.radians(
        [100.0 + 15.0 * math.sin(2 * math.pi * 0.25 * s), -100.0 - 20.0 * math.sin(2 * math.pi * 0.2 * s)]
    )


def received_reference(t: float) -> np.ndarray:
    """What the study's controller saw: the uninitialised 0 before the first packet, the Touch after."""
    return touch_joints(t) if t >= FIRST_PACKET else np.zeros(2)


def slave_limits() -> JointLimits:
    """The A-2085-06 limits of joints 2 and 3 (X8-16 and X8-9)."""
    full = joint_limits()
    idx = list(SLAVE_JOINTS)
    return JointLimits(
        full.position_lower[idx],
        full.position_upper[idx],
        full.velocity[idx],
        full.acceleration[idx],
        full.jerk[idx],
        full.effort[idx],
    )


@dataclass
class Run:
    """One simulated run, sampled every cycle: time (s), the reference the law tracked q_d, the slave's
    q, q̇, q̈ (rad, rad/s, rad/s²) and torque τ (N·m), and the peaks of |q̇| and |q̈| per joint."""

    t: np.ndarray
    q_d: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tau: np.ndarray

    @property
    def peak_speed(self) -> np.ndarray:
        return np.abs(self.dq).max(axis=0)

    @property
    def peak_acceleration(self) -> np.ndarray:
        return np.abs(self.ddq).max(axis=0)


def _rk4(arm: PlanarArm, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, dt: float) -> None:
    """Advance (q, q̇) in place by one classical Runge–Kutta step with τ held (zero-order hold)."""
    k1v = arm.forward_dynamics(q, dq, tau)
    k1q = dq.copy()
    k2q = dq + 0.5 * dt * k1v
    k2v = arm.forward_dynamics(q + 0.5 * dt * k1q, k2q, tau)
    k3q = dq + 0.5 * dt * k2v
    k3v = arm.forward_dynamics(q + 0.5 * dt * k2q, k3q, tau)
    k4q = dq + dt * k3v
    k4v = arm.forward_dynamics(q + dt * k3q, k4q, tau)
    q += dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
    dq += dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)


def simulate(
    duration: float = 8.0,
    smoothed: bool = True,
    headroom: float = REFERENCE_HEADROOM,
    arm: PlanarArm | None = None,
) -> Run:
    """The study's experiment: the slave starts at rest at q = 0 and tracks the received reference (raw,
    or through a ReferenceSmoother seeded from the slave's state and limited to ``headroom`` × the
    hardware limits) with law (34) and the gravity compensation of section 7."""
    arm = study_arm() if arm is None else arm
    n = int(round(duration / DT))
    q, dq = np.zeros(2), np.zeros(2)
    integral, tau, gravity = np.zeros(2), np.zeros(2), np.zeros(2)
    limits = slave_limits().scaled(headroom, headroom, headroom)
    smoother = ReferenceSmoother(DT, limits) if smoothed else None
    if smoother is not None:
        smoother.reset(q, dq)
    run = Run(DT * np.arange(n), *(np.zeros((n, 2)) for _ in range(5)))
    for k in range(n):
        target = received_reference(run.t[k])
        q_d = smoother.update(target).q if smoother is not None else target
        error = q - q_d
        integral += error * DT
        tau[:] = -K_P * error - K_I * integral - K_D * dq + arm.gravity(q, gravity)
        run.q_d[k], run.q[k], run.dq[k], run.tau[k] = q_d, q, dq, tau
        run.ddq[k] = arm.forward_dynamics(q, dq, tau)
        _rk4(arm, q, dq, tau, DT)
    return run


def plot(raw: Run, smooth: Run, path: Path) -> None:
    """Fig. 16 style: slave joints 2 and 3 against the Touch's (top), their speeds against the limits."""
    limits = slave_limits()
    touch = np.array([received_reference(t) for t in raw.t])
    fig = Figure(figsize=(13, 8))
    FigureCanvasAgg(fig)  # render with Agg, no pyplot state
    axes = fig.subplots(2, 2, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    for col, joint in enumerate(SLAVE_JOINTS):
        v, a = limits.velocity[col], limits.acceleration[col]
        ax = axes[0, col]
        ax.plot(raw.t, np.degrees(touch[:, col]), color="0.55", lw=3.5, alpha=0.6, label="Touch, as received")
        ax.plot(
            smooth.t,
            np.degrees(smooth.q_d[:, col]),
            color="tab:blue",
            lw=1,
            ls=":",
            label="smoothed reference",
        )
        for run, name, color in ((raw, "raw", "tab:red"), (smooth, "smoothed", "tab:blue")):
            peaks = f"peak |q̇| {run.peak_speed[col]:.2f} rad/s, |q̈| {run.peak_acceleration[col]:.1f} rad/s²"
            label = f"slave, {name}: {peaks}"
            ax.plot(run.t, np.degrees(run.q[:, col]), color=color, lw=1.6, label=label)
        ax.axvline(FIRST_PACKET, color="0.3", lw=0.8, ls="-.")
        jump = np.degrees(touch_joints(FIRST_PACKET)[col])
        ax.annotate(
            f"first packet: 0° → {jump:.0f}°",
            xy=(FIRST_PACKET, jump / 2),
            xytext=(FIRST_PACKET + 0.35, jump / 2),
            arrowprops={"arrowstyle": "->", "color": "0.3"},
            fontsize=9,
            va="center",
        )
        ax.set_title(f"joint {joint + 1}  (limits {v:.2f} rad/s, {a:.0f} rad/s²)")
        ax.set_ylabel("angle [deg]")
        ax.set_ylim(*((-15, 175) if col == 0 else (-195, 15)))
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8.5)

        ax = axes[1, col]
        for run, name, color in ((raw, "raw", "tab:red"), (smooth, "smoothed", "tab:blue")):
            ax.plot(run.t, run.dq[:, col], color=color, lw=1.3, label=f"slave speed, {name}")
        ax.axhline(v, color="k", ls="--", lw=0.9, label=f"limit ±{v:.2f} rad/s")
        ax.axhline(-v, color="k", ls="--", lw=0.9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("speed [rad/s]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right" if col == 0 else "lower right", fontsize=8.5)
    fig.suptitle(
        "Fig. 16 replayed on the planar model: law (34), K_P = 8, K_I = 8, K_D = 3, gravity compensated, "
        "1 kHz\nraw reference (the study's start-up jump) vs the same reference through the ruckig "
        f"ReferenceSmoother (at {REFERENCE_HEADROOM:.0%} of the joint limits)"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/seed_fig16.png"), help="PNG to write")
    parser.add_argument("--duration", type=float, default=8.0, help="simulated time [s]")
    args = parser.parse_args(argv)
    raw = simulate(args.duration, smoothed=False)
    smooth = simulate(args.duration, smoothed=True)
    plot(raw, smooth, args.out)
    for name, run in (("raw", raw), ("smoothed", smooth)):
        speed, acceleration = run.peak_speed.round(2), run.peak_acceleration.round(1)
        print(f"{name:9s} peak |q̇| {speed} rad/s, peak |q̈| {acceleration} rad/s²")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
