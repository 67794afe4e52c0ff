"""The camera's pose relative to the arm base, estimated from the arm itself (extrinsic self-calibration).

The arm is its own calibration target: its kinematics are known and the encoders give q, so at every view
the observed depth of the arm's pixels must lie on the capsules rendered at the measured q. We

1. segment the arm's pixels without using the pose: the scene behind the arm is static and the arm moves,
   so the per-pixel farthest valid depth over all views is the background, and a pixel clearly nearer than
   it in one view is the arm (or a passer-by, which the robust loss below rejects). With one view only,
   every valid pixel is a candidate and the 3-D gate does the selection;
2. back-project them to 3-D points in the camera frame (depth along the optical axis times the pixel ray);
3. register those points against the capsule surfaces at each view's q: residual = distance from the
   world point to the nearest link axis minus the link radius, minimised over the 6-DoF world-from-camera
   pose by Levenberg-Marquardt (analytic Jacobian, rotation about the points' centroid so rotation and
   translation are decoupled), inside iteratively reweighted Huber weights and a 3-D gate that starts wide
   (≥ 12 cm, a few cm / degrees of mounting error) and shrinks to ~4 robust sigmas;
4. report the pose, its residual (RMS point-to-surface distance, inlier share, the silhouette agreement
   before/after: the share of the arm's rendered pixels whose depth matches the observation) and its
   uncertainty: the formal 1-sigma from the Gauss-Newton covariance and a leave-one-view-out jackknife
   (pixels of one view are correlated, so the formal value is optimistic; the larger of the two is
   :attr:`CalibrationResult.std_position_m` / ``std_rotation_deg``).

numpy only: six parameters and a few thousand points need no optimisation library.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from controller.config.perception import CameraConfig
from controller.control.arm_model import ArmModel
from controller.perception.arm_depth import arm_segments, render_arm
from controller.perception.camera_model import PinholeCamera

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CalibrationView:
    """One observation: a depth image (m along the optical axis, 0 = invalid) and the measured q."""

    depth_m: NDArray[np.floating]
    q: FloatArray


@dataclass(frozen=True)
class ArmAgreement:
    """How the observed depth agrees with the arm rendered at q (the self-filter's view of the pose)."""

    footprint: int
    """Valid pixels inside the arm's rendered (unpadded) footprint."""
    matched: int
    """... whose depth lies within the padded capsule's [near - tol, far + tol]: the arm is where expected."""
    missing: int
    """... whose depth is *behind* that interval: the background is seen where the arm should be."""
    occluded: int
    """... in front of it: something between camera and arm (a hand), says nothing about the pose."""

    @property
    def matched_fraction(self) -> float:
        return self.matched / self.footprint if self.footprint else float("nan")

    @property
    def missing_fraction(self) -> float:
        """Share of the footprint's unoccluded pixels where the arm is missing: ~0 at the right pose."""
        seen = self.matched + self.missing
        return self.missing / seen if seen else float("nan")


def arm_agreement(cam: PinholeCamera, arm: ArmModel, q: FloatArray, depth_m: NDArray[np.floating], *,
                  pad: float, tol: float,
                  renders: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None = None
                  ) -> ArmAgreement:
    """``renders``: (near, padded near, padded far) of the arm at this q, when the caller has them already
    (the mapper renders the same for its self-filter): the monitor then costs a few array passes over the
    footprint's bounding box, not two more renders of the whole image."""
    if renders is None:
        near0, _ = render_arm(cam, arm, q)
        near, far = render_arm(cam, arm, q, pad)
    else:
        near0, near, far = renders
    fin = np.isfinite(near0)
    rows, cols = np.flatnonzero(fin.any(axis=1)), np.flatnonzero(fin.any(axis=0))
    if rows.size == 0:
        return ArmAgreement(0, 0, 0, 0)
    box = (slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1))
    near0, near, far = near0[box], near[box], far[box]
    d = np.asarray(depth_m, dtype=float)[box]
    foot = np.isfinite(near0) & (d > 0) & np.isfinite(d)
    behind = foot & (d > far + tol)
    front = foot & (d < near - tol)
    n = int(foot.sum())
    miss, occ = int(behind.sum()), int(front.sum())
    return ArmAgreement(n, n - miss - occ, miss, occ)


# ---------------------------------------------------------------------------------------------- geometry

def rotvec_matrix(w: FloatArray) -> FloatArray:
    """Rodrigues: the rotation by |w| radians about w."""
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = np.asarray(w, dtype=float) / th
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(th) * kx + (1.0 - np.cos(th)) * (kx @ kx)


def rotation_angle_deg(ra: FloatArray, rb: FloatArray) -> float:
    """Angle of the rotation between two rotation matrices (degrees)."""
    r = ra.T @ rb
    sin2 = float(np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]))  # 2 sin(angle)
    return float(np.degrees(np.arctan2(sin2, float(np.trace(r)) - 1.0)))  # precise near 0, unlike arccos


def perturbed(cam: PinholeCamera, shift_m: Sequence[float], rotvec_deg: Sequence[float]) -> PinholeCamera:
    """``cam`` moved by ``shift_m`` (world) and turned by ``rotvec_deg`` (world axis × angle) about its centre."""
    rot = rotvec_matrix(np.radians(np.asarray(rotvec_deg, dtype=float))) @ cam.rotation
    return cam.with_pose(cam.position + np.asarray(shift_m, dtype=float), rot)


def camera_rays(cam: PinholeCamera) -> FloatArray:
    """(H, W, 3) pixel rays in the camera frame, z component 1."""
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    return np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1)


def _closest(x: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Closest points on segments a-b (N, L, 3) to points x (N, 3) -> (N, L, 3)."""
    ab = b - a
    t = np.einsum("nlk,nlk->nl", x[:, None, :] - a, ab) / np.maximum(np.einsum("nlk,nlk->nl", ab, ab), 1e-18)
    return np.asarray(a + np.clip(t, 0.0, 1.0)[..., None] * ab)


# ---------------------------------------------------------------------------------------------- data

@dataclass(frozen=True)
class ArmPoints:
    points: FloatArray
    """(N, 3) candidate arm points in the camera frame."""
    view: NDArray[np.int64]
    """(N,) the view each point came from."""
    a: FloatArray
    b: FloatArray
    """(V, L, 3) link axis segments per view (world)."""
    radius: FloatArray
    """(L,) link radii."""


def arm_points(views: Sequence[CalibrationView], cam: PinholeCamera, arm: ArmModel, *, max_range: float,
               background_margin: float = 0.03) -> ArmPoints:
    """The views' arm pixels as camera-frame points (step 1-2 of the module docstring)."""
    if not views:
        raise ValueError("calibration needs at least one view")
    depth = np.stack([np.asarray(v.depth_m, dtype=float) for v in views])
    if depth.shape[1:] != (cam.height, cam.width):
        raise ValueError(f"views are {depth.shape[2]}x{depth.shape[1]}, the camera is {cam.width}x{cam.height}")
    valid = np.isfinite(depth) & (depth > 0) & (depth <= max_range)
    if len(views) > 1:
        bg = np.where(valid, depth, -np.inf).max(axis=0)
        cand = valid & (depth < bg[None] - background_margin)
    else:
        cand = valid
    rays = camera_rays(cam)
    k, v, u = np.nonzero(cand)
    pts = rays[v, u] * depth[k, v, u][:, None]
    segs = np.stack([arm_segments(arm, np.asarray(view.q, dtype=float)) for view in views])
    return ArmPoints(pts, k.astype(np.int64), segs[:, :, 0], segs[:, :, 1], arm.widths / 2.0)


def residuals(ap: ArmPoints, pos: FloatArray, rot: FloatArray, sel: NDArray[np.int64] | None = None,
              front: bool = False) -> tuple[FloatArray, FloatArray]:
    """Signed point-to-surface distances (m) and their gradients w.r.t. the world point (unit normals).

    ``front``: a point clearly behind a link's axis as seen from the camera scores r + its distance from
    the axis (the camera only sees the links' front halves), so the coarse stage cannot settle with the
    cloud on the back halves, a depth offset of one link diameter. The fine stage drops it: at the limbs
    noise flips points across the axis's horizon and the penalty would bias the fit."""
    p = ap.points if sel is None else ap.points[sel]
    k = ap.view if sel is None else ap.view[sel]
    x = p @ rot.T + pos
    c = _closest(x, ap.a[k], ap.b[k])
    diff = x[:, None, :] - c
    dist = np.linalg.norm(diff, axis=2)
    # a camera sees a capsule's front: a point on the far side of a link's axis (as seen from the camera) is
    # r + its distance from the axis away from the visible surface, else a depth offset of one diameter
    # (the point cloud lying on the links' back halves) would be an exact minimum
    res = dist - ap.radius[None, :]
    if front:
        view = pos[None, :] - x
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        back = np.einsum("nlk,nk->nl", diff, view) < -0.5 * dist
        res = np.where(back, dist + ap.radius[None, :], res)
    j = np.argmin(res, axis=1)
    idx = np.arange(x.shape[0])
    g = diff[idx, j] / np.maximum(dist[idx, j], 1e-12)[:, None]
    return res[idx, j], g


# ---------------------------------------------------------------------------------------------- estimate

@dataclass(frozen=True)
class CalibrationResult:
    initial: PinholeCamera
    camera: PinholeCamera
    """The estimated camera (intrinsics unchanged, pose calibrated)."""
    rms_m: float
    """RMS point-to-surface residual of the inliers."""
    inliers: int
    points: int
    views: int
    std_position_m: FloatArray
    std_rotation_deg: FloatArray
    """1-sigma per world axis: the larger of the formal (Gauss-Newton) and the leave-one-view-out estimate."""
    formal_std_position_m: FloatArray
    formal_std_rotation_deg: FloatArray
    agreement_before: float
    agreement_after: float
    """Share of the footprint's unoccluded valid pixels where the arm is seen at its rendered depth."""
    iterations: int
    converged: bool
    condition: float
    """Condition number of the normal equations: large means the views do not pin the pose down."""

    @property
    def shift_m(self) -> float:
        return float(np.linalg.norm(self.camera.position - self.initial.position))

    @property
    def turn_deg(self) -> float:
        return rotation_angle_deg(self.initial.rotation, self.camera.rotation)

    def camera_config(self, base: CameraConfig) -> CameraConfig:
        """``base`` with the calibrated pose (position, look-at at the old look-at distance, roll)."""
        dist = float(np.linalg.norm(np.asarray(base.look_at_m) - np.asarray(base.position_m))) or 1.0
        look, roll = self.camera.look_at_roll(dist)
        p, a = (round(float(x), 6) for x in self.camera.position), (round(float(x), 6) for x in look)
        return replace(base, position_m=(next(p), next(p), next(p)), look_at_m=(next(a), next(a), next(a)),
                       roll_deg=round(roll, 6))

    def report(self) -> dict[str, object]:
        look, roll = self.camera.look_at_roll(1.0)
        return {
            "position_m": [round(float(x), 5) for x in self.camera.position],
            "look_at_m": [round(float(x), 5) for x in look], "roll_deg": round(roll, 4),
            "shift_from_configured_m": round(self.shift_m, 5), "turn_from_configured_deg": round(self.turn_deg, 4),
            "rms_residual_mm": round(1e3 * self.rms_m, 3), "inliers": self.inliers, "points": self.points,
            "views": self.views,
            "std_position_mm": [round(1e3 * float(x), 3) for x in self.std_position_m],
            "std_rotation_deg": [round(float(x), 4) for x in self.std_rotation_deg],
            "formal_std_position_mm": [round(1e3 * float(x), 3) for x in self.formal_std_position_m],
            "formal_std_rotation_deg": [round(float(x), 4) for x in self.formal_std_rotation_deg],
            "arm_agreement_before": round(self.agreement_before, 4),
            "arm_agreement_after": round(self.agreement_after, 4),
            "iterations": self.iterations, "converged": self.converged, "condition": float(f"{self.condition:.3g}"),
        }


@dataclass(frozen=True)
class _Fit:
    pos: FloatArray
    rot: FloatArray
    inlier: NDArray[np.bool_]
    weights: FloatArray
    rms: float
    jtj: FloatArray
    sigma2: float
    pivot: FloatArray
    iterations: int
    converged: bool


def _fit(ap: ArmPoints, pos: FloatArray, rot: FloatArray, sel: NDArray[np.int64], *, gate0: float,
         min_gate: float, sigma_floor: float, max_iter: int, shrink: float = 0.85, front: bool = False) -> _Fit:
    gate = gate0
    lam = 1e-3
    converged = False
    it = 0
    step: FloatArray
    w = np.zeros(sel.shape[0])
    inl = np.zeros(sel.shape[0], dtype=bool)
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is reported)
        r, g = residuals(ap, pos, rot, sel, front)
        a_in = np.abs(r) < gate
        if a_in.sum() < 12:
            break
        sigma = max(sigma_floor, 1.4826 * float(np.median(np.abs(r[a_in]))))
        prev_gate = gate
        gate = max(min_gate, min(gate, max(4.0 * sigma, shrink * gate)))  # shrink slowly: no early lock-in
        inl = np.abs(r) < gate
        hub = 1.345 * sigma
        w = np.where(inl, np.minimum(1.0, hub / np.maximum(np.abs(r), 1e-12)), 0.0)
        x = ap.points[sel] @ rot.T + pos
        pivot = np.average(x, axis=0, weights=np.maximum(w, 1e-12))
        jac = np.concatenate([g, np.cross(x - pivot, g)], axis=1)  # d r / d (t, w): g.dt + g.(w x (x - m))
        jw = jac * w[:, None]
        jtj = jac.T @ jw
        jtr = jw.T @ r
        cost = float(np.sum(w * r * r))
        step = np.zeros(6)
        for _ in range(8):  # Levenberg-Marquardt: accept a step that lowers the (fixed-weight) cost
            step = np.asarray(-np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-12), jtr), dtype=float)
            rs = rotvec_matrix(step[3:])
            rot_n = rs @ rot
            pos_n = rs @ (pos - pivot) + pivot + step[:3]
            rn, _ = residuals(ap, pos_n, rot_n, sel, front)
            if float(np.sum(w * rn * rn)) <= cost:
                pos, rot = pos_n, rot_n
                lam = max(lam / 3.0, 1e-7)
                break
            lam *= 10.0
        else:
            step = np.zeros(6)
        if np.linalg.norm(step[:3]) < 2e-6 and np.linalg.norm(step[3:]) < 2e-6 and gate == prev_gate:
            converged = True
            break
    r, g = residuals(ap, pos, rot, sel)
    inl = np.abs(r) < gate
    x = ap.points[sel] @ rot.T + pos
    pivot = x[inl].mean(axis=0) if inl.any() else pos
    jac = np.concatenate([g, np.cross(x - pivot, g)], axis=1)
    jw = jac * w[:, None]
    jtj = jac.T @ jw
    wsum = float(w.sum())
    sigma2 = float(np.sum(w * r * r)) / max(wsum - 6.0, 1.0)
    rms = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("nan")
    return _Fit(pos, rot, inl, w, rms, jtj, sigma2, pivot, it, converged)


def _mean_agreement(cam: PinholeCamera, arm: ArmModel, views: Sequence[CalibrationView], pad: float,
                    tol: float) -> float:
    seen = matched = 0
    for v in views:
        a = arm_agreement(cam, arm, v.q, v.depth_m, pad=pad, tol=tol)
        seen += a.matched + a.missing
        matched += a.matched
    return matched / seen if seen else float("nan")


def calibrate(views: Sequence[CalibrationView], arm: ArmModel, initial: PinholeCamera, *, max_range: float = 4.0,
              noise_m: float = 0.003, gate_m: float = 0.12, agreement_pad_m: float = 0.0,
              max_iter: int = 200, jackknife: bool = True) -> CalibrationResult:
    """Estimate the world-from-camera pose from ``views`` starting at ``initial`` (see the module docstring).

    ``gate_m``: the widest point-to-surface distance considered at the start; it must exceed the initial
    error's displacement of the arm (3 cm plus 2° at 1.6 m is ~9 cm)."""
    ap = arm_points(views, initial, arm, max_range=max_range)
    n = ap.points.shape[0]
    if n < 50:
        raise ValueError(f"only {n} arm pixels in {len(views)} views: is the arm in the image and moving?")
    kw = {"gate0": gate_m, "min_gate": max(4.0 * noise_m, 0.004), "sigma_floor": max(noise_m / 3.0, 5e-4),
          "max_iter": max_iter}
    all_sel = np.arange(n)
    coarse = _fit(ap, initial.position.copy(), initial.rotation.copy(), all_sel, front=True,
                  **kw)  # type: ignore[arg-type]
    fit = _fit(ap, coarse.pos, coarse.rot, all_sel, **{**kw, "gate0": 4.0 * kw["min_gate"]})  # type: ignore[arg-type]
    if fit.inlier.sum() < 30:
        raise ValueError("calibration found no consistent arm surface (too few inliers): check that the "
                         "configured pose is within a few cm / degrees and that q matches the images")
    cam = initial.with_pose(fit.pos, fit.rot)
    # formal covariance of (t, w) about the pivot; the camera centre moves by t + w x (p - m)
    try:
        cov = fit.sigma2 * np.linalg.inv(fit.jtj)
        cond = float(np.linalg.cond(fit.jtj))
    except np.linalg.LinAlgError:
        cov, cond = np.full((6, 6), np.inf), float("inf")
    pm = fit.pos - fit.pivot
    a = np.concatenate([np.eye(3), -np.array([[0.0, -pm[2], pm[1]], [pm[2], 0.0, -pm[0]], [-pm[1], pm[0], 0.0]])],
                       axis=1)
    f_pos = np.sqrt(np.maximum(np.diag(a @ cov @ a.T), 0.0))
    f_rot = np.degrees(np.sqrt(np.maximum(np.diag(cov[3:, 3:]), 0.0)))
    s_pos, s_rot = f_pos.copy(), f_rot.copy()
    if jackknife and len(views) >= 4:
        poss, rots = [], []
        jk = {**kw, "gate0": 4.0 * kw["min_gate"], "max_iter": 40}
        for k in range(len(views)):
            sel = np.nonzero(ap.view != k)[0]
            f = _fit(ap, fit.pos.copy(), fit.rot.copy(), sel, **jk)  # type: ignore[arg-type]
            poss.append(f.pos)
            rots.append(rotvec_log(f.rot @ fit.rot.T))
        nv = len(views)
        pj, rj = np.asarray(poss), np.asarray(rots)
        j_pos = np.sqrt((nv - 1) / nv * np.sum((pj - pj.mean(axis=0)) ** 2, axis=0))
        j_rot = np.degrees(np.sqrt((nv - 1) / nv * np.sum((rj - rj.mean(axis=0)) ** 2, axis=0)))
        s_pos, s_rot = np.maximum(s_pos, j_pos), np.maximum(s_rot, j_rot)
    tol = 3.0 * noise_m + 0.002
    return CalibrationResult(initial, cam, fit.rms, int(fit.inlier.sum()), n, len(views), s_pos, s_rot, f_pos, f_rot,
                             _mean_agreement(initial, arm, views, agreement_pad_m, tol),
                             _mean_agreement(cam, arm, views, agreement_pad_m, tol), fit.iterations, fit.converged,
                             cond)


def rotvec_log(r: FloatArray) -> FloatArray:
    """Inverse of :func:`rotvec_matrix` (angles below 180°)."""
    c = np.clip((float(np.trace(r)) - 1.0) / 2.0, -1.0, 1.0)
    th = float(np.arccos(c))
    if th < 1e-9:
        return np.zeros(3)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return np.asarray(th / (2.0 * np.sin(th)) * v)


def calibration_configurations(arm: ArmModel, n: int = 12, seed: int = 0, reach: float = 0.85,
                               min_height_m: float = 0.0) -> FloatArray:
    """``n`` configurations spread over the joint limits (seeded), every joint at or above ``min_height_m``
    above the base: diverse link directions pin down all six pose parameters, and a raised arm stays clear
    of the table it stands on."""
    rng = np.random.default_rng(seed)
    out: list[FloatArray] = []
    tries = 0
    while len(out) < n and tries < 1000 * n:
        tries += 1
        q = rng.uniform(-reach, reach, arm.n) * arm.limits
        if np.all(arm.joint_positions(q)[1:, 1] - arm.base[1] >= min_height_m):
            out.append(q)
    if len(out) < n:
        raise ValueError("could not find enough calibration configurations inside the joint limits")
    return np.asarray(out)
