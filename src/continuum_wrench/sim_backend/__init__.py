"""Simulated hardware: the plant (robot physics, the "truth"), device emulators that speak
the same wire protocols over python-can's virtual bus and a pseudo-terminal, scenarios and
fault injection. ``sim://`` and ``sim+serial://`` backend URLs resolve to
:mod:`continuum_wrench.sim_backend.devices.backends`.
"""
