"""Control algorithms: finite-state machines over equation slots (issue 4)."""
