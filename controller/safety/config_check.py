"""Which safety functions a configuration leaves off: ``softarm check-config`` prints each as a warning
(the configuration still runs; docs/safety.md says what each function does)."""

from __future__ import annotations

from controller.config import Config
from controller.perception.background import background_path


def safety_warnings(cfg: Config) -> list[str]:
    s, out = cfg.safety, []
    if not s.contact_detection:
        out.append("safety.contact_detection is off: a contact is not noticed, the arm keeps pushing (kp * error) "
                   "into whatever it touches")
    elif s.reaction[-1] == "hold" and s.hold_escalate_s <= 0.0:
        out.append("safety.reaction ends in hold with hold_escalate_s 0: a clamped or pinned body is held "
                   "against, never let go")
    if not cfg.perception.enabled:
        out.append("perception.enabled is off: no C-Force avoidance, speed and separation monitoring, force "
                   "limiting or pre-emptive softening (the camera is not used)")
    else:
        if cfg.cforce.method == "none":
            out.append("cforce.method is none: perception runs but nothing avoids what it sees")
        for key, on, what in (("ssm", s.ssm, "speed and separation monitoring"),
                              ("pfl", s.pfl, "power and force limiting near people"),
                              ("preemptive_stiffness", s.preemptive_stiffness, "pre-emptive softening")):
            if not on:
                out.append(f"safety.{key} is off: no {what}")
        if (s.ssm or s.pfl or s.preemptive_stiffness) and not cfg.perception.static_boxes:
            missing = [c.name for c in cfg.cameras if not background_path(cfg.perception, c).is_file()]
            if missing:
                out.append(f"no static scene for camera(s) {', '.join(missing)} (perception.static_boxes empty, no "
                           "learned background file): every seen point counts as a body, the table too, and SSM "
                           "keeps the arm in a protective stop; configure static_boxes or run softarm "
                           "background learn")
    if cfg.stiffness.policy in ("max", "constant"):
        out.append(f"stiffness.policy is {cfg.stiffness.policy}: the arm does not soften near a person "
                   "(cf_vst or combined do)")
    return out
