"""Experiment layer: demo, reports and plots over run directories."""
