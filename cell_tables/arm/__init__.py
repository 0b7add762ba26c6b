"""A serial arm's task set, compile and continuous optimum (no rclpy).

The PUMA itself is data: ``config/robots/puma560.urdf`` and the model section of
``config/puma560.yaml``, a :class:`cell_tables.serial_arm.SerialArm`
(``cell_tables.models.model_from_file("puma560.yaml")``).

- :mod:`.tasks`: the named rest configurations and rest-to-rest moves of
  ``config/puma560_tasks.yaml``.
- :mod:`.ocp`: the minimum-time optimal-control problem per task (CasADi + IPOPT, imported
  lazily) on the model's generated closed form, re-simulated with Pinocchio.
"""

from .tasks import ArmTask, ArmTaskSet, load_arm_tasks

__all__ = ["ArmTask", "ArmTaskSet", "load_arm_tasks"]
