"""logging layer (see DESIGN.md)."""
