"""Example configuration, example missions and the goal/task domain (data files only)."""
