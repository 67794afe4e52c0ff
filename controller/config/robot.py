"""Arm geometry, muscles, pressures and plant-side sensor/valve figures (docs/design.md#simulated-plant)."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.schema import ConfigError, spec


@dataclass(frozen=True)
class LinkConfig:
    length_m: float = spec(0.3, lo=0.01, hi=2.0, unit="m")
    mass_kg: float = spec(1.0, lo=0.001, hi=50.0, unit="kg")
    width_m: float = spec(0.04, lo=0.001, hi=0.5, unit="m", doc="link thickness (capsule diameter)")


@dataclass(frozen=True)
class RobotConfig:
    """Three revolute joints in a vertical plane; q = 0 is the arm pointing straight up."""

    gravity_mps2: float = spec(9.81, lo=0.0, hi=20.0, unit="m/s^2")
    links: tuple[LinkConfig, ...] = spec(
        [LinkConfig(0.30, 1.0, 0.04), LinkConfig(0.25, 0.6, 0.04), LinkConfig(0.15, 0.3, 0.04)], length=3
    )
    joint_limit_rad: tuple[float, ...] = spec([1.0, 1.0, 1.0], lo=0.05, hi=3.0, unit="rad", length=3,
                                              doc="symmetric limits |q_j| <= value")
    damping_max_nms: tuple[float, ...] = spec([3.0, 1.2, 0.25], lo=0.0, hi=100.0, unit="Nms/rad", length=3,
                                              doc="joint damping at P_t max; scales with P_t")
    base_xy_m: tuple[float, float] = spec([0.0, 0.0], lo=-10.0, hi=10.0, unit="m",
                                          doc="position of joint 1 in the world plane")
    max_joint_speed_radps: tuple[float, ...] = spec([20.0, 25.0, 50.0], lo=0.1, hi=100.0, unit="rad/s", length=3,
                                                    doc="the joints' physical speed limit: an encoder that moves "
                                                        "faster between two frames is implausible (a fault)")


@dataclass(frozen=True)
class MuscleConfig:
    """Tondu-Lopez McKibben model F = pi r0^2 P [a(1-k eps)^2 - b]."""

    r0_m: float = spec(0.007, lo=0.001, hi=0.05, unit="m")
    l0_m: float = spec(0.20, lo=0.02, hi=2.0, unit="m")
    alpha0_deg: float = spec(23.0, lo=5.0, hi=60.0, unit="deg")
    k: float = spec(1.25, lo=0.5, hi=3.0)
    eps0: float = spec(0.10, lo=0.0, hi=0.3, doc="contraction ratio of both muscles at q = 0")
    pulley_radius_m: tuple[float, ...] = spec([0.030, 0.020, 0.012], lo=0.001, hi=0.2, unit="m", length=3)


@dataclass(frozen=True)
class PressureConfig:
    p_max_bar: float = spec(4.0, lo=0.1, hi=10.0, unit="bar", doc="per-muscle gauge pressure limit")
    pt_max_bar: float = spec(5.0, lo=0.1, hi=20.0, unit="bar", doc="total pressure P_t at 100 % stiffness")
    sensor_range_bar: tuple[float, float] = spec([-0.5, 6.0], lo=-2.0, hi=12.0, unit="bar",
                                                 doc="what a pressure sensor can read: a reading outside is a "
                                                     "fault (a gauge sensor never reads -3 bar)")

    def validate(self) -> None:
        lo, hi = self.sensor_range_bar
        if not lo < 0.0 < self.p_max_bar < hi:
            raise ConfigError(f"sensor_range_bar = {[lo, hi]}: must hold 0 and p_max_bar = {self.p_max_bar} "
                              "strictly inside it (noise reads slightly below 0, a full muscle at p_max)")
        if self.pt_max_bar > 2 * self.p_max_bar:
            raise ConfigError(
                f"pt_max_bar = {self.pt_max_bar}: must be <= 2 * p_max_bar = {2 * self.p_max_bar} bar"
            )


@dataclass(frozen=True)
class PlantConfig:
    """Figures of the simulated plant only (valves, sensors, physics rate, force plate)."""

    valve_lag_s: float = spec(0.05, lo=0.0, hi=1.0, unit="s", doc="first-order valve time constant")
    valve_dead_time_s: float = spec(0.01, lo=0.0, hi=0.5, unit="s")
    pressure_noise_bar: float = spec(0.005, lo=0.0, hi=0.5, unit="bar", doc="sensor noise std")
    encoder_counts_per_rev: int = spec(65536, lo=256, hi=2**24)
    physics_rate_hz: float = spec(2000.0, lo=200.0, hi=20000.0, unit="Hz")
    force_plate_k_npm: float = spec(1.5e5, lo=1e3, hi=1e7, unit="N/m")
    force_plate_c_nspm: float = spec(100.0, lo=0.0, hi=1e4, unit="Ns/m")
    seed: int = spec(1, lo=0, hi=2**31 - 1)
