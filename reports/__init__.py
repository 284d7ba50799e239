"""PDF reports (matplotlib) over lbl's result objects."""
