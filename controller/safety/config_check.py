"""Which safety functions a configuration leaves off: ``softarm check-config`` prints each as a warning
(the configuration still runs; docs/safety.md says what each function does and "Shipped defaults" which
measurement each default rests on).

Warnings name what a configuration turns off that the shipped defaults have on; :func:`safety_notes` names the
functions the defaults themselves leave off for a measured reason (SSM, PFL, pre-emptive softening), so the
default configuration checks without a warning once its static scene is known (configured boxes or a learned
background: the one warning a fresh install gets) and an operator still reads what is not there.
"""

from __future__ import annotations

from controller.config import Config
from controller.perception.arm_depth import link_margins_m, poses_in_view
from controller.perception.background import background_path
from controller.perception.precompute import geometry_from_config


def safety_warnings(cfg: Config) -> list[str]:
    s, per, out = cfg.safety, cfg.perception, []
    if not s.contact_detection:
        out.append("safety.contact_detection is off: a contact is not noticed, the arm keeps pushing (kp * error) "
                   "into whatever it touches")
    elif s.reaction[-1] == "hold" and s.hold_escalate_s <= 0.0:
        out.append("safety.reaction ends in hold with hold_escalate_s 0: a clamped or pinned body is held "
                   "against, never let go")
    if not per.enabled:
        out.append("perception.enabled is off: no C-Force avoidance, speed and separation monitoring, force "
                   "limiting or pre-emptive softening (the camera is not used)")
    else:
        out.extend(_avoidance_warnings(cfg))
        if not s.yield_to_bodies:
            out.append("safety.yield_to_bodies is off: the task's reference drives the arm on towards a body it "
                       "is predicted to meet, and the arm settles where the C-Force balances the pull")
        elif not (s.yield_near_standing and s.yield_near_moving and s.yield_near_lead):
            off = [k for k, v in (("yield_near_standing", s.yield_near_standing),
                                  ("yield_near_moving", s.yield_near_moving),
                                  ("yield_near_lead", s.yield_near_lead)) if not v]
            out.append(f"safety.{' and '.join(off)} off: a body already within S_p(0, 0) + Z_d of the arm (or "
                       "about to be) is left to the C-Force, which can hold the arm millimetres from it (or let "
                       "one that follows the arm push through)")
        if (s.ssm or s.pfl or s.preemptive_stiffness or s.yield_to_bodies) and not per.static_boxes:
            missing = [c.name for c in cfg.cameras if not background_path(per, c).is_file()]
            if missing:
                out.append(f"no static scene for camera(s) {', '.join(missing)} (perception.static_boxes empty, no "
                           "learned background file): every seen point counts as a body, the table too: SSM "
                           "keeps the arm in a protective stop, and the yield backs the arm off the table wherever "
                           "the task comes within S_p(0, 0) + Z_d of it; configure static_boxes or run softarm "
                           "background learn")
    if cfg.stiffness.policy in ("max", "constant"):
        out.append(f"stiffness.policy is {cfg.stiffness.policy}: the arm does not soften near a person "
                   "(cf_vst or combined do)")
    return out


def _avoidance_warnings(cfg: Config) -> list[str]:
    """With perception on: the parts of the avoidance the hand experiments showed to be needed, turned off."""
    cf, ctl, per, out = cfg.cforce, cfg.control, cfg.perception, []
    if cf.method == "none":
        return ["cforce.method is none: perception runs but nothing avoids what it sees"]
    if not cf.taper:
        out.append("cforce.taper is off (the paper's field): F_R steps to its clamp as cells enter the radius; "
                   "in real time the arm chatters between the body and its joint limit")
    if ctl.cforce_damping <= 0.0:
        out.append("control.cforce_damping is 0: the arm bounces off the field back into the body (slow hand, "
                   "CF-VST: 0.5 cm minimum clearance at 0 against 10.7 cm at 5)")
    if ctl.cforce_leash_rad <= 0.0:
        out.append("control.cforce_leash_rad is 0: the PD attractor grows past what F_R holds and drives the arm "
                   "through a hand standing in its path")
    if not ctl.hold_on_saturation:
        out.append("control.hold_on_saturation is off: with F_R at its clamp the reference keeps pulling the arm "
                   "into the body")
    if per.grey_policy == "ignore":
        out.append("perception.grey_policy is ignore: a body hidden behind a seen surface or in a dropout is not "
                   "avoided")
    if not per.fallback_hold and per.fallback_motion != "stop":
        out.append("perception.fallback_hold is off and fallback_motion is away: with vision lost the arm keeps "
                   "moving on a map that is getting older")
    if not per.fallback_contact:
        out.append("perception.fallback_contact is off: with vision lost a contact is not floated off")
    out.extend(_coverage_warnings(cfg))
    return out


def _coverage_warnings(cfg: Config) -> list[str]:
    """Cameras that do not see the arm's whole workspace: the cells they miss are grey for them (unknown)."""
    out = []
    for c in cfg.cameras:
        geom, cam = geometry_from_config(cfg, c)
        share = float(poses_in_view(geom, cam, link_margins_m(geom, cfg.perception.eps_m)).mean())
        if share < 1.0:
            out.append(f"camera {c.name} covers {100 * share:.1f} % of the C-space cells: at the others the arm "
                       "(with the margin) leaves its image, so they are unknown to it (grey; with one camera, or "
                       "where no other camera covers them, the arm is repelled from them under grey_policy "
                       "occupied): aim the camera so that it sees the whole workspace")
    return out


def safety_notes(cfg: Config) -> list[str]:
    """Safety functions that are off, also in the shipped defaults, and why (measured: docs/experiments.md)."""
    s = cfg.safety
    out: list[str] = []
    if not cfg.perception.enabled:
        return out
    for key, on, what in (("ssm", s.ssm, "speed and separation monitoring"),
                          ("pfl", s.pfl, "power and force limiting near people"),
                          ("preemptive_stiffness", s.preemptive_stiffness, "pre-emptive softening")):
        if not on:
            out.append(f"safety.{key} is off: no {what} (off by default: on the 100-seed hand suite SSM + PFL + "
                       "pre-emptive softening gave more contacts, 31 against 22, stopping the arm in a fast "
                       "hand's path; docs/experiments.md)")
    return out
