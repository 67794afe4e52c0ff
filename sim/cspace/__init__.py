"""The paper's 2-D C-space simulator (§V, Fig. 7-8): a point manipulator, an ellipse C-obstacle seen only
every update period, every C-Force method on the same scenario."""

from sim.cspace.metrics import Metrics, metrics_of
from sim.cspace.obstacle import Ellipse
from sim.cspace.run import Run, run_method, run_scenario
from sim.cspace.scenario import Mobility, Scenario, load_scenario, scenario_from_dict

__all__ = ["Ellipse", "Metrics", "Mobility", "Run", "Scenario", "load_scenario", "metrics_of", "run_method",
           "run_scenario", "scenario_from_dict"]
