"""Simulation checks of an exported asset (DESIGN.md "Simulation check").

- :mod:`sim_checks.replay`: the observed joint values replayed kinematically in MuJoCo,
  rendered from every capture camera (depth + per-link segmentation), compared with the
  capture's part masks and depth;
- :mod:`sim_checks.physics`: Menagerie-style stepping under actuator noise, per-joint
  actuator sweeps (DOF, limits), helical pitch measured under the soft equality;
- :mod:`sim_checks.cross_sim`: link poses of the URDF in PyBullet and yourdfpy and of the
  USD read back with usd-core against MuJoCo's at sampled joint values;
- :mod:`sim_checks.report`: thresholds applied, ``sim_check.json`` and the replay video.

:func:`run_check` runs all of them.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before any `import mujoco`

from sim_checks.config import CheckConfig  # noqa: E402
from sim_checks.report import run_check  # noqa: E402

__all__ = ["CheckConfig", "run_check"]
