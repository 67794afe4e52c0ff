"""The root configuration: one frozen tree, built from YAML or from the embedded defaults."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.bus import BoardsConfig, BusConfig
from controller.config.cforce import CForceConfig, StiffnessConfig
from controller.config.loop import ControlConfig, LoopConfig
from controller.config.perception import CameraConfig, PerceptionConfig
from controller.config.recorder import FlightRecorderConfig
from controller.config.robot import MuscleConfig, PlantConfig, PressureConfig, RobotConfig
from controller.config.schema import spec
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
    flight_recorder: FlightRecorderConfig = spec(FlightRecorderConfig())
