"""Shared test set-up. Every networked test binds 127.0.0.1 only; zenoh configs come from the project's own
loopback-only session module, never from zenoh's defaults."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
