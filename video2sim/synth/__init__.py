"""`video2sim synth`: procedural articulated scenes rendered in MuJoCo, written as captures."""

from video2sim.synth.objects import CATEGORIES
from video2sim.synth.render import SynthOptions, synthesize

__all__ = ["CATEGORIES", "SynthOptions", "synthesize"]
