"""Tools for looking at runs after the fact: `python -m a3c.tools.<name>` (plot, efficiency, units)."""
