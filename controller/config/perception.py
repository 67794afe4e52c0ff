"""Depth camera and C-obstacle mapping settings (paper §II, docs/design.md#perception)."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.schema import ConfigError, spec


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole depth camera; pose is the camera frame in the world (x right, y up, z out of plane)."""

    name: str = spec("cam0")
    width: int = spec(160, lo=16, hi=4096, unit="px")
    height: int = spec(120, lo=16, hi=4096, unit="px")
    fx_px: float = spec(140.0, lo=1.0, hi=1e5)
    fy_px: float = spec(140.0, lo=1.0, hi=1e5)
    cx_px: float = spec(80.0, lo=0.0, hi=4096.0)
    cy_px: float = spec(60.0, lo=0.0, hi=4096.0)
    position_m: tuple[float, float, float] = spec([0.0, 0.35, 1.6], lo=-20.0, hi=20.0, unit="m")
    look_at_m: tuple[float, float, float] = spec([0.0, 0.35, 0.0], lo=-20.0, hi=20.0, unit="m")
    roll_deg: float = spec(0.0, lo=-180.0, hi=180.0, unit="deg",
                           doc="rotation of the image about the optical axis (positive turns image x towards "
                               "image y); with position_m and look_at_m the full 6-DoF pose "
                               "(softarm calibrate camera writes all three)")
    depth_unit_m: float = spec(0.001, lo=1e-5, hi=0.1, unit="m", doc="metres per depth count")
    rate_hz: float = spec(30.0, lo=1.0, hi=240.0, unit="Hz")
    latency_ms: float = spec(60.0, lo=0.0, hi=1000.0, unit="ms")
    noise_m: float = spec(0.003, lo=0.0, hi=0.2, unit="m")
    invalid_fraction: float = spec(0.01, lo=0.0, hi=0.9)
    max_range_m: float = spec(4.0, lo=0.1, hi=50.0, unit="m")
    max_frame_age_ms: float = spec(1000.0, lo=10.0, hi=60000.0, unit="ms",
                                   doc="a depth frame captured longer ago than this (controller's clock) is "
                                       "refused as a replay or clock jump")
    max_clock_skew_ms: float = spec(100.0, lo=0.0, hi=60000.0, unit="ms",
                                    doc="a depth frame stamped further in the future than this is refused")
    device_mode: str = spec("", doc="depth mode asked of a RealSense (softarm camera --source realsense): "
                                    "WIDTHxHEIGHT@FPS, e.g. 848x480@30 or 424x240@90, decimated to width x height; "
                                    "empty: width x height at rate_hz")

    def validate(self) -> None:
        from controller.config.zenoh import check_name

        check_name("name", self.name)
        if len(self.name.encode()) > 16:  # the depth wire header holds 16 bytes of camera id
            raise ConfigError(f"name = {self.name!r}: at most 16 bytes (the depth frame's camera id field)")
        import re

        m = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*@\s*(\d+(?:\.\d+)?)\s*", self.device_mode)
        if self.device_mode.strip() and not m:
            raise ConfigError(f"device_mode = {self.device_mode!r}: must be WIDTHxHEIGHT@FPS, e.g. 848x480@30")
        if m and (int(m.group(1)) < self.width or int(m.group(2)) < self.height):
            raise ConfigError(f"device_mode = {self.device_mode!r}: smaller than the perception image "
                              f"{self.width}x{self.height} (it is decimated down, never up)")


@dataclass(frozen=True)
class StaticBoxConfig:
    """A fixed part of the workcell (table, wall, fixture) as an axis-aligned box in the world frame."""

    name: str = spec("fixture")
    min_m: tuple[float, float, float] = spec([-0.5, -0.5, -0.5], lo=-50.0, hi=50.0, unit="m")
    max_m: tuple[float, float, float] = spec([0.5, 0.5, 0.5], lo=-50.0, hi=50.0, unit="m")

    def validate(self) -> None:
        for a, lo, hi in zip("xyz", self.min_m, self.max_m, strict=True):
            if not lo < hi:
                raise ConfigError(f"static box {self.name!r}: min_m.{a} = {lo} must be < max_m.{a} = {hi}")


@dataclass(frozen=True)
class PerceptionConfig:
    enabled: bool = spec(True, doc="softarm controller runs the perception worker on the camera's depth key (on: a "
                                   "camera is configured; without frames the vision-lost fallback holds the arm; "
                                   "false only for a cell with no camera, check-config warns)")
    stale_speed_scale: float = spec(0.5, lo=0.05, hi=1.0,
                                    doc="vision stale: the reference's joint speed limits times this")
    stale_stiffness: str = spec("low", choices=["low", "v_vst", "keep"],
                                doc="vision stale after an operator release: fallback_stiffness_pct ('low'), "
                                    "V-VST, or the configured policy (while held it is always 'low')")
    grid: int = spec(32, lo=8, hi=128, doc="C-space cells per joint axis")
    eps_m: float = spec(0.03, lo=0.0, hi=0.5, unit="m", doc="safety margin of eq. 2")
    self_filter_pad_m: float = spec(0.02, lo=0.0, hi=0.3, unit="m")
    self_filter_lag_ms: float = spec(5.0, lo=0.0, hi=200.0, unit="ms",
                                     doc="error of the capture-time q estimate the self-filter allows for: each "
                                         "joint's uncertainty is |qdot| times this (qdot from consecutive frames' "
                                         "q), the arm's surface may be that much nearer than drawn (capped at the "
                                         "pad); 0 = none")
    stale_after_ms: float = spec(250.0, lo=10.0, hi=10000.0, unit="ms", doc="vision-stale flag threshold")
    cache_dir: str = spec("~/.cache/softarm", doc="precomputed arm depth maps")
    obstacle_depth_m: float = spec(0.25, lo=0.0, hi=100.0, unit="m",
                                   doc="assumed depth of a seen obstacle behind its surface; an arm further "
                                       "behind it is 'occluded' (grey), not occupied")
    invalid_fill_px: int = spec(1, lo=0, hi=10, unit="px",
                                doc="an isolated dropout (a hole within (2n+1)^2 px) takes the nearest obstacle "
                                    "depth within n px; any larger hole is unknown (grey)")
    grey_policy: str = spec("occupied", choices=["occupied", "ignore"],
                            doc="grey (hidden / unknown) C-space cells: 'occupied' = the C-Force acts on them like "
                                "on seen ones (safe for a person hidden behind a seen surface or in a dropout); "
                                "'ignore' = reported only (the paper)")
    # bodies (docs/perception.md "Static scene and bodies")
    bodies: bool = spec(True, doc="segment and track the non-static obstacle pixels (separation, approach speed)")
    static_boxes: tuple[StaticBoxConfig, ...] = spec([], doc="configured static scene: pixels on these are static")
    background_file: str = spec("", doc="learned background (softarm camera-background); '' = "
                                        "<cache_dir>/background-<camera>-<W>x<H>.npz")
    background_sigma: float = spec(4.0, lo=1.0, hi=20.0,
                                   doc="a pixel within this many noise sigmas of the static scene is static")
    body_min_px: int = spec(12, lo=1, hi=100000, unit="px", doc="smallest connected foreground region tracked")
    track_gate_m: float = spec(0.3, lo=0.01, hi=5.0, unit="m", doc="largest centroid jump matched to a track")
    track_accel_mps2: float = spec(6.0, lo=0.1, hi=100.0, unit="m/s^2",
                                   doc="constant-velocity filter's process noise (body acceleration, 1 sigma)")
    track_max_missed: int = spec(3, lo=0, hi=100, doc="frames a track coasts unseen before it is dropped")
    approach_sigma_max_mps: float = spec(0.25, lo=0.01, hi=10.0, unit="m/s",
                                         doc="a track's approach speed is reported (else None: unknown, the safety "
                                             "layer's human_speed_mps) once its velocity's 1-sigma is at most this")
    background_change_s: float = spec(2.0, lo=0.1, hi=600.0, unit="s",
                                      doc="static-scene pixels seen missing this long: reported as a changed "
                                          "background (fixture moved, camera knocked)")
    fallback_human_speed_mps: float = spec(1.6, lo=0.0, hi=10.0, unit="m/s",
                                           doc="vision lost: the last map grows as a body moving this fast could "
                                               "have moved since its capture (docs/supervisor.md)")
    fallback_growth_max_m: float = spec(0.5, lo=0.0, hi=5.0, unit="m",
                                        doc="vision lost: the map stops growing at this Cartesian distance")
    fallback_growth_clear_m: float = spec(0.1, lo=0.0, hi=5.0, unit="m",
                                          doc="vision lost: the growth stops this far (Cartesian bound) short of "
                                              "the arm where vision was lost: grown right up to it, the map's "
                                              "F_R shoves the held arm (into bodies the camera never saw)")
    fallback_hold: bool = spec(True, doc="vision lost: protective stop of the reference until frames return or "
                                         "an operator sends release (false: keep moving at stale_speed_scale)")
    fallback_stiffness_pct: float = spec(50.0, lo=1.0, hi=100.0, unit="%",
                                         doc="vision lost: P_t while held (never the V-VST maximum)")
    fallback_motion: str = spec("stop", choices=["away", "stop"],
                                doc="vision lost: 'away' = the task moves on only away from the remembered bodies; "
                                    "'stop' = a protective stop for as long as vision is lost (but for the "
                                    "retreat from a body still approaching)")
    fallback_contact: bool = spec(True, doc="vision lost: contact detection at fallback_contact_scale times the "
                                            "configured thresholds; a contact floats the arm (tau = G) at the "
                                            "softest P_t that holds it (controller/safety/blind_guard.py)")
    fallback_contact_scale: float = spec(0.75, lo=0.05, hi=1.0,
                                         doc="vision lost: safety.contact_threshold_nm times this")
    fallback_retreat: bool = spec(True, doc="vision lost: the arm retreats, bounded by fallback_growth_max_m, "
                                            "from a body tracked as still approaching at the loss")
    fallback_retract_m: float = spec(0.1, lo=0.0, hi=1.0, unit="m",
                                     doc="vision lost: after a blind contact's float the arm moves on this far "
                                         "(Cartesian bound) along the direction the body pushed it, then holds "
                                         "(0 = hold where pushed; controller/safety/blind_guard.py)")
    fallback_clear_m: float = spec(1.0, lo=0.0, hi=2.0, unit="m",
                                   doc="vision lost: the held arm moves away (bounded by fallback_growth_max_m, "
                                       "at 0.25 m/s) from every body the last frame tracked within this distance "
                                       "of it, moving or not, until it is this far from all of them (0 = off; "
                                       "needs the static scene: controller/safety/blind_guard.py)")
    fallback_bend_rad: float = spec(0.0, lo=0.0, hi=1.5, unit="rad",
                                    doc="vision lost, while clearing (fallback_clear_m): joints 2..n are also bent "
                                        "on to at least this much, so a push along a straight link can yield "
                                        "(0 = off)")
    cpu_affinity: tuple[int, ...] = spec([], lo=0, hi=4095,
                                         doc="isolation process: CPUs the perception process runs on; [] = any")
    nice: int = spec(-5, lo=-20, hi=19,
                     doc="isolation process: the perception process's nice value. Below 0 it is served before "
                         "ordinary processes (a viewer, a recorder, a build) when the cores are busy: a starved "
                         "perception process means stale vision and a protective stop. Needs root, "
                         "CAP_SYS_NICE or RLIMIT_NICE (systemd LimitNICE=); refused, it stays at the "
                         "inherited value with a warning. The loop is SCHED_FIFO and above it whatever this is")
    isolation: str = spec("process", choices=["process", "thread"],
                          doc="softarm controller: perception (depth frames, eq. 2) in its own process, handing "
                              "snapshots over shared memory, or a thread of the loop's process")
    monitor_rate_hz: float = spec(2.0, lo=0.1, hi=30.0, unit="Hz", doc="occupancy picture publish rate")
