"""kafo-tuner: predict crutch-assisted walking with an active KAFO and choose its knee setting."""

from .model import CrutchModel, build_model
from .subject import Device, Subject

__all__ = ["CrutchModel", "Device", "Subject", "build_model"]
__version__ = "0.1.0"
