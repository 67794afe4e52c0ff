"""The paper's configuration, stated once: what the reproductions of Table I, Fig. 7-11 (and the tests that check
the paper's numbers) run with, now that the shipped defaults are the safe ones (docs/safety.md "Shipped
defaults").

The paper's field is untapered with a small K_S and clamp, the Arimoto PD pulls without leash or extra
damping along F_R, the stiffness is MAX (68-100 % when a row picks a VST policy, K2 1), and nothing beyond
the C-Force and the stiffness policy acts: no contact detection, SSM, PFL, pre-emptive softening or yield.
Experiments that reproduce the paper call :func:`paper_config` on whatever configuration they are given, so
a change of the defaults no longer moves their rows.
"""

from __future__ import annotations

from typing import Any

from controller.config import Config, load_config, with_keys

#: dotted key -> the value the paper's experiments use (the embedded defaults before the safe defaults)
PAPER_KEYS: dict[str, Any] = {
    "cforce.method": "md",
    "cforce.ks": 0.02,
    "cforce.max_force_nm": [6.0, 3.0, 1.0],
    "cforce.taper": False,
    "control.cforce_leash_rad": 0.0,
    "control.cforce_damping": 0.0,
    "stiffness.policy": "max",
    "stiffness.min_pct": 68.0,
    "stiffness.max_pct": 100.0,
    "stiffness.k1": 1.0,
    "stiffness.k2": 1.0,
    "safety.contact_detection": False,
    "safety.ssm": False,
    "safety.pfl": False,
    "safety.preemptive_stiffness": False,
    "safety.yield_to_bodies": False,
}


def paper_config(cfg: Config | None = None) -> Config:
    """``cfg`` (default: the loaded configuration) with the paper's C-Force, PD companions, stiffness and no
    safety layer (:data:`PAPER_KEYS`); everything else (robot, plant, camera, grid) is kept."""
    return with_keys(cfg if cfg is not None else load_config(), PAPER_KEYS)
