"""daq layer (see DESIGN.md): the rig (:mod:`.rig`, also ``continuum_wrench.Rig``), the
acquisition service (:mod:`.service`), its runner, replay, motion and the supervisor.

Nothing is imported here: import from the submodules (each has its ``__all__``).
"""

__all__: list[str] = []
