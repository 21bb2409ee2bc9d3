"""kafo-tuner: predict crutch-assisted walking with an active KAFO and choose its knee setting."""

from .study.check import check_prediction
from .ocp.formulation import Formulation
from .gait.knee import KneeTrajectory, PerLegKnee
from .model.crutch_model import CrutchModel, build_model
from .gait.observed import ObservedGait
from .study.predict import predict
from .study.prediction import Prediction
from .ocp.progress import StopSolve
from .ocp.settings import PRESETS, SolveSettings
from .model.subject import Device, Subject
from .study.sweep import sweep

__all__ = ["CrutchModel", "Device", "Formulation", "KneeTrajectory", "ObservedGait", "PerLegKnee", "PRESETS",
           "Prediction", "SolveSettings", "StopSolve", "Subject", "build_model", "check_prediction", "predict", "sweep"]
__version__ = "0.1.0"
