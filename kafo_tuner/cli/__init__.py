"""The command line: ``kafo-tuner model|predict|sweep|serve``."""
