"""ISO/TS 15066 body-region figures the safety layer and the experiments use (docs/safety.md).

Per region: the transient and quasi-static contact force limits (N), the effective mass of the body part
(kg) and its contact stiffness (N/m), as listed for the power-and-force-limiting model of the standard's
Annex A.
"""

from __future__ import annotations

import math

ISO: dict[str, dict[str, float]] = {
    "hand": {"transient_n": 280.0, "quasi_static_n": 140.0, "mass_kg": 0.6, "stiffness_npm": 75e3},
    "forearm": {"transient_n": 320.0, "quasi_static_n": 160.0, "mass_kg": 2.0, "stiffness_npm": 40e3},
    "chest": {"transient_n": 280.0, "quasi_static_n": 140.0, "mass_kg": 40.0, "stiffness_npm": 25e3},
}
#: v_h of the standard's separation distance when the approach speed is not measured (m/s)
DEFAULT_HUMAN_SPEED_MPS = 1.6


def reduced_mass(m_body_kg: float, m_robot_kg: float) -> float:
    """mu = (1/m_H + 1/m_R)^-1 of the two-body collision model (kg)."""
    return 1.0 / (1.0 / m_body_kg + 1.0 / max(m_robot_kg, 1e-9))


def pfl_max_speed(region: str, m_robot_kg: float, transient: bool = True) -> float:
    """v_rel,max = F_max / sqrt(mu k) (m/s): the relative speed at which a free (transient) impact of the
    body region with the arm's effective mass reaches the region's force limit (quasi-static limit when
    ``transient`` is False)."""
    lim = ISO[region]
    f = lim["transient_n"] if transient else lim["quasi_static_n"]
    return f / math.sqrt(reduced_mass(lim["mass_kg"], m_robot_kg) * lim["stiffness_npm"])


def impact_peak_force(region: str, m_robot_kg: float, v_rel_mps: float) -> float:
    """The inverse of :func:`pfl_max_speed`: peak force (N) of a free impact at ``v_rel``: v sqrt(mu k)."""
    lim = ISO[region]
    return v_rel_mps * math.sqrt(reduced_mass(lim["mass_kg"], m_robot_kg) * lim["stiffness_npm"])
