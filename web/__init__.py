"""The physiotherapist's web pages (static files served by the API at / and /static)."""

from pathlib import Path

STATIC_DIR = Path(__file__).resolve().parent / "static"

__all__ = ["STATIC_DIR"]
