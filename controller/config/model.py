"""The root configuration: one frozen tree, built from YAML or from the embedded defaults."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.bus import BoardsConfig, BusConfig
from controller.config.cforce import CForceConfig, StiffnessConfig
from controller.config.loop import ControlConfig, LoopConfig
from controller.config.perception import CameraConfig, PerceptionConfig
from controller.config.recorder import FlightRecorderConfig
from controller.config.robot import MuscleConfig, PlantConfig, PressureConfig, RobotConfig
from controller.config.safety import SafetyConfig
from controller.config.schema import ConfigError, spec
from controller.config.zenoh import ZenohConfig


@dataclass(frozen=True)
class Config:
    robot: RobotConfig = spec(RobotConfig())
    muscles: MuscleConfig = spec(MuscleConfig())
    pressure: PressureConfig = spec(PressureConfig())
    plant: PlantConfig = spec(PlantConfig())
    bus: BusConfig = spec(BusConfig())
    boards: BoardsConfig = spec(BoardsConfig())
    loop: LoopConfig = spec(LoopConfig())
    control: ControlConfig = spec(ControlConfig())
    zenoh: ZenohConfig = spec(ZenohConfig())
    camera: CameraConfig = spec(CameraConfig())
    perception: PerceptionConfig = spec(PerceptionConfig())
    cforce: CForceConfig = spec(CForceConfig())
    stiffness: StiffnessConfig = spec(StiffnessConfig())
    safety: SafetyConfig = spec(SafetyConfig())
    flight_recorder: FlightRecorderConfig = spec(FlightRecorderConfig())
    extra_cameras: tuple[CameraConfig, ...] = spec(
        [], doc="the cameras after the first; in YAML write `camera:` as a list instead (the loader splits it)")

    @property
    def cameras(self) -> tuple[CameraConfig, ...]:
        """Every camera, the first (``camera``) first: ``camera:`` may be one mapping or a list of them."""
        return (self.camera, *self.extra_cameras)

    def camera_named(self, name: str | None) -> CameraConfig:
        """The camera called ``name`` (None: the first)."""
        if name is None:
            return self.camera
        for c in self.cameras:
            if c.name == name:
                return c
        raise ConfigError(f"no camera named {name!r}; configured: {', '.join(c.name for c in self.cameras)}")

    def validate(self) -> None:
        names = [c.name for c in self.cameras]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(f"camera: names must be unique (they key the depth topic and the cache): {dup[0]!r} "
                              "is used twice")
