"""Whole-body visual control: perception of a frame, the controllers (the paper's and the baseline),
and the closed loop that drives a rig toward a target image."""

from src.control.controller import StepResult, TargetError, VisualController, WholeBodyController
from src.control.loop import ModuleCountError, run_episode
from src.control.variants import build_controller

__all__ = ["ModuleCountError", "StepResult", "TargetError", "VisualController", "WholeBodyController",
           "build_controller", "run_episode"]
