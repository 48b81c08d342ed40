"""Tuning: metrics, objectives and optimistix loops (issue 6)."""
