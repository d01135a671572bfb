"""Simulated hardware: the plant (robot physics, the "truth"), device emulators that speak
the same wire protocols over a python-can bus (a Unix socket pair between processes, virtual
within one) and a pseudo-terminal, scenarios and fault injection; the board runs in its own
process by default (``devices.board_process``). ``sim://`` and ``sim+serial://`` backend
URLs resolve to :mod:`continuum_wrench.sim_backend.devices.backends`.
"""

__all__: list[str] = []  # import from the submodules (each has its ``__all__``)
