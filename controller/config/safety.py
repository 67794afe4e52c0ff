"""Safety functions beyond avoidance: contact detection and reaction, speed and separation monitoring (SSM),
power and force limiting (PFL), pre-emptive softening (docs/safety.md). Every function can be switched off
(``softarm check-config`` warns when one is)."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.schema import ConfigError, spec

REACTIONS = ("hold", "float", "retract")
BODY_REGIONS = ("hand", "forearm", "chest")


@dataclass(frozen=True)
class SafetyConfig:
    contact_detection: bool = spec(True, doc="generalized-momentum observer on the joints; reacts to a contact")
    observer_gain_per_s: float = spec(100.0, lo=1.0, hi=2000.0, unit="1/s",
                                      doc="K_O: the residual follows the external torque with this bandwidth")
    contact_threshold_nm: tuple[float, ...] = spec([4.5, 1.8, 0.3], lo=0.01, hi=1000.0, unit="Nm", length=3,
                                                   doc="|residual_j| above this is a contact")
    contact_inertia_uncertainty: float = spec(0.2, lo=0.0, hi=0.9,
                                              doc="relative error of the arm model's link masses and inertias: "
                                                  "each joint's threshold grows by this times its inertial "
                                                  "torque |M(q) qdd + C qd| as the observer estimates it "
                                                  "(dynamic threshold; 0 = the static thresholds only)")
    contact_confirm_samples: int = spec(3, lo=1, hi=20,
                                        doc="a joint must stay above its threshold, with the same sign, for this "
                                            "many consecutive encoder samples (a single displaced sample gives "
                                            "a one-sample spike of alternating sign, a contact does not)")
    observer_settle_s: float = spec(0.012, lo=0.0, hi=0.04, unit="s",
                                    doc="after a feedback gap (> 2.5 loop periods) or a restart the observer "
                                        "bridges this long before it differences momentum again (the samples "
                                        "that follow a stall are late, the velocity filter resettles)")
    contact_release_ratio: float = spec(0.5, lo=0.05, hi=1.0,
                                        doc="a contact has ended when every |residual_j| < ratio * threshold")
    contact_limit_margin_rad: float = spec(0.03, lo=0.0, hi=0.5, unit="rad",
                                           doc="a joint this close to its hard stop is not used for detection")
    reaction: tuple[str, ...] = spec(["retract", "hold"], choices=list(REACTIONS),
                                     doc="stages run in order on a contact: hold (stop the reference, minimum "
                                         "stiffness), float (gravity compensation only, minimum stiffness), "
                                         "retract (move retract_rad away along the residual)")
    retract_rad: float = spec(0.1, lo=0.0, hi=1.0, unit="rad", doc="how far a retract moves (joint space)")
    reaction_stiffness_pct: float = spec(30.0, lo=1.0, hi=100.0, unit="%", doc="stiffness while reacting")
    hold_escalate_s: float = spec(0.2, lo=0.0, hi=10.0, unit="s",
                                  doc="a hold still pressed this long turns to float (a clamp is released); "
                                      "0 = never")
    resume_clear_s: float = spec(1.0, lo=0.0, hi=600.0, unit="s",
                                 doc="resume the task by itself once the contact has been clear this long "
                                     "(and the separation, when known, above resume_clear_m); 0 = only on "
                                     "the operator's resume command")
    resume_clear_m: float = spec(0.15, lo=0.0, hi=5.0, unit="m", doc="separation needed for an automatic resume")
    ssm: bool = spec(False, doc="speed and separation monitoring (ISO/TS 15066 5.5.4); needs a perception source")
    ssm_carry_on_mps: float = spec(0.0, lo=0.0, hi=10.0, unit="m/s",
                                   doc="SSM does not stop the arm for a body whose *measured* approach speed is at "
                                       "least this when the stop could not end before it arrives (separation / "
                                       "speed < T_r + T_s): such a stop waits in a fast hand's path; the C-Force "
                                       "and the contact reaction act instead (0 = off, always stop)")
    ssm_evade: bool = spec(False, doc="instead of SSM's protective stop on the path, move the arm off a moving "
                                      "body's line of travel (the track's nearest point and velocity); a body "
                                      "whose line already misses the arm by evade_clear_m does not stop it")
    evade_clear_m: float = spec(0.15, lo=0.0, hi=1.0, unit="m",
                                doc="how far off a moving body's line of travel the evasion puts the arm's "
                                    "nearest point (the body's own width is on top of its nearest point)")
    evade_min_speed_mps: float = spec(0.3, lo=0.0, hi=5.0, unit="m/s",
                                      doc="a tracked body slower than this is not evaded: SSM stops for it")
    evade_max_rad: float = spec(0.5, lo=0.0, hi=2.0, unit="rad",
                                doc="largest evasion step (joint space, the largest joint)")
    yield_to_bodies: bool = spec(True, doc="the reference stands aside for a moving tracked body: when going on "
                                            "with the task would bring the arm within S_p(0, 0) of the body's "
                                            "constant-velocity prediction over yield_horizon_s and standing keeps "
                                            "more clearance, the reference stands where the arm is (backed off "
                                            "along the separation) until going on is clear")
    yield_horizon_s: float = spec(1.0, lo=0.1, hi=3.0, unit="s", doc="how far ahead the yield compares going on "
                                                                    "with the task and standing")
    yield_min_speed_mps: float = spec(0.1, lo=0.0, hi=2.0, unit="m/s",
                                      doc="a tracked body slower than this is not yielded to (a standing body: the "
                                          "C-Force keeps the arm off it), unless yield_near_standing")
    yield_near_standing: bool = spec(True, doc="the yield also stands aside for a slower (standing) tracked body "
                                                "once it is within S_p(0, 0) + Z_d of the arm, and then backs "
                                                "the arm off to S_p(0, 0) from it: the C-Force alone can hold an "
                                                "arm millimetres from a standing hand, inside its margin, where "
                                                "it chatters (docs/safety.md)")
    yield_near_moving: bool = spec(True, doc="with yield_near_standing: a moving tracked body within S_p(0, 0) + "
                                              "Z_d of the arm is backed off from too (by what it closes in T_r, "
                                              "and to S_p(0, 0)), not only one the task drives the arm into: "
                                              "the held reference and its leash let a slow body that follows "
                                              "the arm push through the field (docs/safety.md)")
    yield_near_lead: bool = spec(True, doc="with yield_near_moving: the 'near' radius grows by what the body "
                                          "closes in the system's reaction time T_r (its measured approach "
                                          "speed x T_r), so the back-off starts before it is within S_p(0, 0) "
                                          "+ Z_d, not as it gets there")
    human_speed_mps: float = spec(1.6, lo=0.0, hi=5.0, unit="m/s", doc="v_h when no approach speed is measured")
    processing_s: float = spec(0.015, lo=0.0, hi=1.0, unit="s",
                               doc="perception time per frame (mapping + C-Force prepare), part of T_r")
    stopping_time_s: float = spec(0.5, lo=0.0, hi=5.0, unit="s",
                                  doc="T_s: protective stop from full speed until every |qd| < 0.05 rad/s, "
                                      "measured on the plant (0.43-0.50 s, docs/safety.md)")
    stopping_distance_m: float = spec(0.17, lo=0.0, hi=2.0, unit="m",
                                      doc="B: the tip's travel in that stop, measured (0.075-0.167 m)")
    intrusion_m: float = spec(0.0, lo=0.0, hi=1.0, unit="m", doc="C: reach of a body part before it is seen")
    sensor_uncertainty_m: float = spec(0.03, lo=0.0, hi=1.0, unit="m", doc="Z_d: separation measurement error")
    robot_uncertainty_m: float = spec(0.01, lo=0.0, hi=1.0, unit="m", doc="Z_r: arm position error")
    unknown_speed_scale: float = spec(0.5, lo=0.0, hi=1.0,
                                      doc="reference speed scale while the separation is unknown")
    resume_speed_rate_per_s: float = spec(5.0, lo=0.1, hi=1000.0, unit="1/s",
                                          doc="how fast the speed scale may rise again (it falls at once); "
                                              "5/s: 0.2 s from a stop to full speed (docs/safety.md)")
    pfl: bool = spec(False, doc="power and force limiting: cap the arm's speed near a person (Annex A)")
    body_region: str = spec("hand", choices=list(BODY_REGIONS), doc="the region PFL protects (its limits)")
    preemptive_stiffness: bool = spec(False, doc="soften from separation and time to contact (composes with "
                                                "the configured policy: the lower P_t wins)")
    preempt_distance_m: float = spec(0.2, lo=0.0, hi=5.0, unit="m",
                                     doc="separation at which pre-emptive softening starts")
    preempt_ttc_s: float = spec(0.3, lo=0.0, hi=10.0, unit="s",
                                doc="time to contact at which the arm is already at the reaction stiffness")

    def validate(self) -> None:
        if not self.reaction:
            raise ConfigError("reaction: needs at least one stage (hold, float or retract)")
        for stage in self.reaction[:-1]:
            if stage != "retract":
                raise ConfigError(f"reaction: {stage!r} never ends, so it can only be the last stage "
                                  f"(got {list(self.reaction)})")
