"""experiments layer (see DESIGN.md): the bench, calibration, palpation and fidelity studies,
the design charts, their reports and plots.

Nothing is imported here: import from the submodules (each has its ``__all__``).
"""

__all__: list[str] = []
