"""The schema of history.jsonl: one `Record` per outer iteration.

Optional fields are written only when the iteration produced them, in the order declared here
(so a line reads: what was evaluated, what the extensions did, the candidates, the update).
"""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass
class Record:
    iteration: int                 # j
    robustness: float              # min exact robustness of theta_j over the training states
    worst_sample: int              # index of s0* among the training states
    success_rate: float | None = None  # stop rule "success_rate", on the iterations it checks
    validation_rate: float | None = None  # [train] validate: the validation states' satisfied fraction, when checked
    escape: bool | None = None     # stall: this iteration's smooth phase bypassed the guard
    from_best: bool | None = None  # ... and started from the best iterate (the current one was worse)
    restart: bool | None = None    # stall: back to the best iterate, fresh moments
    reinit: int | None = None      # stall: fresh random initial weights (the how-many-th)
    warm_start: float | None = None  # stall: the warm start ran; the robustness it handed over (method
                                     # "done": those weights satisfy, the run ends with them)
    polish: float | None = None    # stall: the best iterate was polished; the robustness handed over (as warm_start)
    tied: int | None = None        # tie mode: training states tied with the worst
    rho_critical: float | None = None   # rho of the critical candidate theta_c
    rho_waypoint: float | None = None   # rho of the waypoint candidate theta_w
    backoff_scale: float | None = None  # accepted back-off theta_j + (theta_c - theta_j) / scale
    gradient_backoff_scale: float | None = None  # accepted back-off along the critical gradient (with `bundle`: along
                                                 #   the bundle's direction, the candidate's step size / scale)
    bundle: int | None = None           # the guard refused the smooth phase: the critical predicates the bundle step climbed
    rho_smooth: float | None = None     # guard: rho after the smooth phase
    smooth_backoff_scale: float | None = None    # guard: accepted back-off along the smooth step
    zero_gradient: bool | None = None   # the critical gradient at theta_j vanished (its predicate reads an unreachable state)
    reachable: bool | None = None       # ... so theta_c climbed the best critical predicate among the reachable states
    soft_b: float | None = None         # the soft smooth phase ran, with this LB4TL sharpness
    method: str = ""               # the update: waypoint | critical | smooth | rejected | done
    elapsed_s: float = 0.0         # training time so far
    updates: dict | None = None    # update counts so far: waypoint, critical, smooth

    def to_json(self) -> dict:
        """The history line's object: the fields that are set, in declaration order."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

