"""Shared test helpers: small scenarios built in code, and a headless matplotlib."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
