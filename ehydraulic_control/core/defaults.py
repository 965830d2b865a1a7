"""Defaults shared by every layer, each written once (docs/testing.md: "One source for
each default"; a test fails on the same value typed as a default elsewhere)."""

from __future__ import annotations

__all__ = ["DEFAULT_RATE_HZ"]

#: the control and SYNC rate a node, a tool or a run takes unless told [Hz]
DEFAULT_RATE_HZ = 1000.0
