"""Errors raised for bad road input."""

from __future__ import annotations


class RoadsError(ValueError):
    """Road data that cannot be imported: the message names the feature and what is wrong."""
