"""Metrics and reports computed from results."""
