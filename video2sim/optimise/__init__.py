"""2DGS articulated dynamic-scene optimisation (paper Sec. 4.1, 4.4, 4.5): the full
``video2sim analyze``. ``run_optimise(cap, init_result, cfg)`` refines an InitResult."""

from video2sim.optimise.config import OptimConfig, preset
from video2sim.optimise.train import OptimResult, optimise

__all__ = ["OptimConfig", "preset", "optimise", "OptimResult"]
