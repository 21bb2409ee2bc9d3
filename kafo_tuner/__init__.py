"""kafo-tuner: predict crutch-assisted walking with an active KAFO and choose its knee setting."""

from .check import check_prediction
from .formulation import Formulation
from .knee import KneeTrajectory, PerLegKnee
from .model import CrutchModel, build_model
from .observed import ObservedGait
from .predict import predict
from .prediction import Prediction
from .progress import StopSolve
from .settings import PRESETS, SolveSettings
from .subject import Device, Subject
from .sweep import sweep

__all__ = ["CrutchModel", "Device", "Formulation", "KneeTrajectory", "ObservedGait", "PerLegKnee", "PRESETS",
           "Prediction", "SolveSettings", "StopSolve", "Subject", "build_model", "check_prediction", "predict", "sweep"]
__version__ = "0.1.0"
