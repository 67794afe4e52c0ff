"""Paper Fig. 11: the real (lock-step) arm through a sequence of targets in a 3-D C-space with a simulated
C-obstacle injected directly (an ellipsoid in joint space as a ``CObstacleSnapshot``), C-Force on.

Per target: reached (final error < tol), minimum clearance of the trajectory to the true ellipsoid
(rad, sampled surface; negative = inside) and collided. The paper's two undesired equilibria show up as
targets not reached: (1) the repulsion balances the free-motion controller in front of the obstacle, (2) the
repulsion drives the arm to the joint-limit boundary (a target whose straight line is blocked near a limit).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.cforce.factory import make_cforce
from controller.config import Config, load_config
from controller.perception.cobstacle import CObstacleSnapshot, grid_axes
from sim.experiments.arm_common import policy_for, write_json
from sim.experiments.hand_scenario import plain_cforce_config
from sim.experiments.paper import paper_config
from sim.plant.arm import SoftArmPlant
from sim.runners.lockstep import LockstepRunner

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Fig11Scenario:
    centre: Vec3 = (0.0, 0.0, 0.0)
    semi_axes: Vec3 = (0.35, 0.30, 0.55)
    start: Vec3 = (0.6, 0.5, 0.3)
    targets: tuple[Vec3, ...] = ((-0.6, -0.4, -0.2), (0.7, -0.6, 0.5), (-0.5, 0.6, -0.5), (0.55, 0.0, 0.0))
    grid: int = 32
    method: str = "md"
    tol_rad: float = 0.05
    timeout_s: float = 6.0
    hold_s: float = 0.3


class StaticSource:
    """A perception source that always hands the loop the same injected snapshot."""

    def __init__(self, snap: CObstacleSnapshot) -> None:
        self.snap = snap

    def latest(self) -> CObstacleSnapshot:
        return self.snap


def ellipsoid_snapshot(sc: Fig11Scenario, limits: FloatArray) -> CObstacleSnapshot:
    axes = grid_axes(limits, sc.grid)
    mesh = np.meshgrid(*axes, indexing="ij")
    r2 = sum(((m - c) / s) ** 2 for m, c, s in zip(mesh, sc.centre, sc.semi_axes, strict=True))
    return CObstacleSnapshot(np.asarray(r2 <= 1.0), axes, 0.0, 1)


def surface_points(sc: Fig11Scenario, n: int = 60) -> FloatArray:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2))
    pts = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1).reshape(-1, 3)
    return np.asarray(pts * np.asarray(sc.semi_axes) + np.asarray(sc.centre))


def clearance(sc: Fig11Scenario, q: FloatArray, surf: FloatArray) -> FloatArray:
    """Distance (rad) from each q to the ellipsoid surface, negative inside."""
    q = np.atleast_2d(q)
    d = np.min(np.linalg.norm(q[:, None, :] - surf[None, :, :], axis=2), axis=1)
    inside = np.sum(((q - np.asarray(sc.centre)) / np.asarray(sc.semi_axes)) ** 2, axis=1) <= 1.0
    return np.where(inside, -d, d)


def run_fig11(out_dir: Path, cfg: Config | None = None, sc: Fig11Scenario | None = None, plots: bool = True,
              progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    sc = sc or Fig11Scenario()
    # the paper's set-up (sim/experiments/paper.py): its plain field, no safety layer (the injected snapshot
    # carries no separation, which SSM would read as unknown and slow the arm down)
    cfg = plain_cforce_config(paper_config(cfg or load_config()), sc.method)
    t_wall = time.perf_counter()
    period = 1.0 / cfg.loop.rate_hz
    plant = SoftArmPlant(cfg, q0=sc.start)
    snap = ellipsoid_snapshot(sc, plant.arm.limits)
    runner = LockstepRunner(cfg, plant=plant, cforce=make_cforce(cfg.cforce),
                            stiffness=policy_for(cfg, "max", 68.0, 100.0, period),
                            perception=StaticSource(snap),
                            record_s=sc.timeout_s * (len(sc.targets) + 1) + 2.0)
    surf = surface_points(sc)
    results: list[dict[str, Any]] = []
    segments: list[tuple[int, int]] = []
    try:
        runner.start()
        runner.service.move_to(np.asarray(sc.start))
        runner.run(0.3)
        for target in sc.targets:
            qt = np.asarray(target)
            i0 = runner.recorder.n
            runner.service.move_to(qt)
            steps = int(round(sc.timeout_s / runner.period))
            need = int(round(sc.hold_s / runner.period))
            inside = 0
            for _ in range(steps):
                runner.step()
                inside = inside + 1 if np.max(np.abs(runner.service.estimator.q - qt)) < sc.tol_rad else 0
                if inside >= need:
                    break
            i1 = runner.recorder.n
            segments.append((i0, i1))
            q = runner.recorder.series("q")[i0:i1]
            t = runner.recorder.series("t")[i0:i1]
            cl = clearance(sc, q[::5], surf)
            err = float(np.max(np.abs(q[-1] - qt)))
            reached = inside >= need
            fr = runner.recorder.series("f_r")[i0:i1]
            r = {"target": list(target), "target_in_cfree": bool(clearance(sc, qt, surf)[0] > 0),
                 "reached": bool(reached), "final_error_rad": err, "time_s": float(t[-1] - t[0]),
                 "min_clearance_rad": float(cl.min()), "collided": bool(cl.min() < 0.0),
                 "max_f_r_nm": [float(x) for x in np.max(np.abs(fr), axis=0)],
                 "final_q": [float(x) for x in q[-1]]}
            if not reached:
                r["stalled"] = ("at a joint limit (undesired equilibrium 2)"
                                if np.any(np.abs(q[-1]) > plant.arm.limits - 0.08)
                                else "F_R balances the free-motion controller (undesired equilibrium 1)")
            results.append(r)
            if progress:
                progress(f"target {target}: reached={reached} final error {err:.3f} rad "
                         f"min clearance {cl.min():.3f} rad collided={cl.min() < 0}" +
                         (f"  stalled: {r['stalled']}" if not reached else ""))
        rec = runner.recorder
        first = segments[0][0] if segments else 0  # before: boot (estimate still 0) and the hold at start
        q_all, fr_all = rec.series("q")[first:].copy(), rec.series("f_r")[first:].copy()
    finally:
        runner.close()
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = []
    if plots:
        plot_fig11(sc, snap, q_all, fr_all, out_dir / "fig11.png")
        figures.append("fig11.png")
    doc = {"experiment": "fig11", "scenario": asdict(sc), "cforce": asdict(cfg.cforce), "targets": results,
           "occupied_cells": int(snap.occupied.sum()), "figures": figures,
           "wall_s": round(time.perf_counter() - t_wall, 2)}
    write_json(out_dir / "results.json", doc)
    return doc


def plot_fig11(sc: Fig11Scenario, snap: CObstacleSnapshot, q: FloatArray, fr: FloatArray, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 6))
    occ = snap.occupied
    # boundary cells only: occupied with a free face neighbour
    pad = np.pad(occ, 1)
    inner = np.ones_like(occ)
    for ax_ in range(3):
        for sh in (-1, 1):
            inner &= np.roll(pad, sh, axis=ax_)[1:-1, 1:-1, 1:-1]
    cells = snap.occupied_centres()[np.flatnonzero((occ & ~inner)[occ])]
    tg = np.asarray(sc.targets)
    idx = np.flatnonzero(np.linalg.norm(fr, axis=1) > 0.5)[::60]
    f = fr[idx] / 40.0 * 0.25
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.scatter(cells[:, 0], cells[:, 1], cells[:, 2], s=4, c="tab:gray", alpha=0.25, depthshade=False,
               label="C-obstacle (boundary cells)")
    ax.plot(q[:, 0], q[:, 1], q[:, 2], color="tab:blue", lw=2, label="trajectory (real plant)")
    if idx.size:
        ax.quiver(q[idx, 0], q[idx, 1], q[idx, 2], f[:, 0], f[:, 1], f[:, 2], color="tab:red", lw=1,
                  linestyle="--", label="C-Force (40 Nm = 0.25 rad)")
    ax.scatter(*sc.start, color="tab:green", s=60, marker="o", label="start")
    ax.scatter(tg[:, 0], tg[:, 1], tg[:, 2], color="tab:orange", s=90, marker="*", label="targets")
    for i, p in enumerate(tg):
        ax.text(p[0], p[1], p[2] + 0.06, f"T{i + 1}", fontsize=9)
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.set_zlim(-1, 1)
    for setter in (ax.set_xticks, ax.set_yticks, ax.set_zticks):
        setter([-1.0, -0.5, 0.0, 0.5, 1.0])  # fewer ticks: the corner labels no longer run into each other
    ax.set_xlabel("q1 (rad)")
    ax.set_ylabel("q2 (rad)")
    ax.set_zlabel("q3 (rad)")
    ax.view_init(elev=22, azim=-60)
    ax.legend(fontsize=7, loc="upper left")
    # the q1-q2 projection with the ellipsoid's outline: where the detours are
    a2 = fig.add_subplot(1, 2, 2)
    th = np.linspace(0, 2 * np.pi, 200)
    a2.fill(sc.centre[0] + sc.semi_axes[0] * np.cos(th), sc.centre[1] + sc.semi_axes[1] * np.sin(th),
            color="0.85", label="C-obstacle (projection)")
    a2.plot(q[:, 0], q[:, 1], color="tab:blue", lw=1.6, label="trajectory (real plant)")
    if idx.size:
        a2.quiver(q[idx, 0], q[idx, 1], f[:, 0], f[:, 1], color="tab:red", angles="xy", scale_units="xy", scale=1,
                  width=0.003, label="C-Force (40 Nm = 0.25 rad)")
    a2.plot(*sc.start[:2], "o", color="tab:green", ms=8, label="start")
    a2.plot(tg[:, 0], tg[:, 1], "*", color="tab:orange", ms=14, ls="none", label="targets")
    for i, p in enumerate(tg):
        a2.annotate(f"T{i + 1}", p[:2], xytext=(6, 6), textcoords="offset points")
    a2.set_xlim(-1, 1)
    a2.set_ylim(-1, 1)
    a2.set_aspect("equal")
    a2.grid(True, lw=0.3)
    a2.set_xlabel("q1 (rad)")
    a2.set_ylabel("q2 (rad)")
    a2.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3)  # outside: no target hidden
    a2.set_title("q1-q2 projection", fontsize=10)
    fig.suptitle("Fig. 11: 3-D C-space, injected ellipsoid C-obstacle; the arm's trajectory and its C-Forces")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
