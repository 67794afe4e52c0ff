"""The paper's 2-D C-space simulator (§V, Fig. 7-8): a point manipulator, an ellipse C-obstacle seen only
every update period, every C-Force method on the same scenario."""

from .metrics import Metrics, metrics_of
from .obstacle import Ellipse
from .run import Run, run_method, run_scenario
from .scenario import Mobility, Scenario, load_scenario, scenario_from_dict

__all__ = ["Ellipse", "Metrics", "Mobility", "Run", "Scenario", "load_scenario", "metrics_of", "run_method",
           "run_scenario", "scenario_from_dict"]
