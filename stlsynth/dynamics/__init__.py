"""Plants and controllers: model equations compiled to batched torch steps, and the closed-loop rollout."""

from .controller import MLPController, OpenLoopController, build_controller, load_weights_json
from .model import Dynamics
from .rollout import rollout

__all__ = ["Dynamics", "MLPController", "OpenLoopController", "build_controller", "load_weights_json",
           "rollout"]
