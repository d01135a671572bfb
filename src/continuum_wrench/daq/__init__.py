"""daq layer (see DESIGN.md)."""
