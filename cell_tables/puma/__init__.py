"""The PUMA 560's waist, shoulder and elbow: dynamics, task set and continuous optimum (no rclpy).

- :mod:`.dynamics`: :class:`Puma560`, a :class:`cell_tables.models.Model` whose source of truth
  is a Pinocchio model; its fast batched path is a closed form generated from that model.
- :mod:`.tasks`: the named rest configurations and rest-to-rest moves of
  ``config/puma560_tasks.yaml``.
- :mod:`.ocp`: the minimum-time optimal-control problem per task (CasADi + IPOPT, imported
  lazily), re-simulated with Pinocchio.
"""

from .dynamics import ClosedFormDynamics, ClosedFormError, Puma560, published_friction
from .tasks import PumaTask, PumaTaskSet, load_puma_tasks

__all__ = ["ClosedFormDynamics", "ClosedFormError", "Puma560", "PumaTask", "PumaTaskSet",
           "load_puma_tasks", "published_friction"]
