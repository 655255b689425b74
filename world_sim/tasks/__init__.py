"""Tasks: one folder each (world, oracles, drawing, scenarios); docs/tasks.md."""
