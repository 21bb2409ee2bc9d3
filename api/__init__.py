"""REST service of kafo-tuner (FastAPI): sweeps as persistent jobs, results, figures, files."""

from .app import create_app

__all__ = ["create_app"]
