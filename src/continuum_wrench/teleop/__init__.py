"""teleop layer (see DESIGN.md)."""
