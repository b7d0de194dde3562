"""Errors raised for bad elevation input."""

from __future__ import annotations


class DemError(ValueError):
    """A DEM file or a request that cannot be served: the message names the file and the problem."""
