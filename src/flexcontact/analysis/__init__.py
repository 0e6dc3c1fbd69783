"""Metrics computed from a Trajectory."""

from ._basic import basic_summary, impact_events

__all__ = ["basic_summary", "impact_events"]
